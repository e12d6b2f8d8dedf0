"""Short-term cooperative collision avoidance (paper section 2.5): prediction to t_hor,
UAV-UAV and UAV-terrain conflict detection, decoupled priority-ordered resolution over a search
tree of manoeuvres, and priority reordering where the decoupled pass fails."""
