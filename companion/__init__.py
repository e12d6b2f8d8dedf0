"""Skylane companion: the autonomy (terrain, model, planning, avoidance) and its MAVLink edge.

Frame convention for the whole project: local ENU — x east [m], y north [m], z up [m] above
local ground. The paper's eq. 4 uses z down (NED); conversion to NED happens only at the MAVLink
edge.
"""
