# Two multirotors head-on along the avenue through the origin of the default city (seed 0), at
# 60 m: the paper's Fig. 17 case. uav1 has the higher priority and keeps its route; uav2 climbs
# and comes back down once they have passed. Frame: local ENU, metres; speeds m/s; times s.
version: 1
name: head-on
seed: 0
terrain: null
defaults:
  vehicle_class: multirotor-delivery
  cruise_speed_mps: 10
  exclusion_radius_m: 3
  altitude_m: 60
vehicles:
  - id: uav1
    start: [-242.4, -437.3]
    goal: [242.4, 437.3]
  - id: uav2
    start: [242.4, 437.3]
    goal: [-242.4, -437.3]
