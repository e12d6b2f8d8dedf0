"""Guided targets on a route: the carrot a GUIDED autopilot chases (pure geometry)."""

from __future__ import annotations

import numpy as np


def carrot(a: np.ndarray, b: np.ndarray, p: np.ndarray, offset: float, ahead: float
           ) -> np.ndarray:
    """Guided target (2,) [m] on leg a->b (shifted ``offset`` m to the right), ``ahead`` m
    past the projection of position p (2,), at most the leg's end.

    A GUIDED autopilot flies straight at its target; chasing a point on the route (not the
    leg's end) makes it converge onto the route line the autonomy predicts, instead of flying
    a line parallel to it from wherever it happens to be.
    """
    d = b - a
    length = float(np.hypot(d[0], d[1]))
    if length < 1e-9:
        return b.copy()
    u = d / length
    right = np.array([u[1], -u[0]])
    a_off = a + offset * right
    s = float(np.clip(np.dot(p - a_off, u), 0.0, length))
    return a_off + min(s + ahead, length) * u
