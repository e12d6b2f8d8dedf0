# Four UAVs over the embedded default city (seed 0) at 150 m, where only a few towers stand.
# Every leg follows an avenue or street centreline of the 29-degree grid, so the straight legs
# are clear of terrain; departures are timed so two pairs meet at two intersections at t = 20 s:
#   A (-322.5, -4.2): uav1 (avenue, northbound) x uav2 (street, eastbound)
#   B (361.2, 74.2):  uav3 (avenue, southbound) x uav4 (street, westbound, then south on an avenue)
# Frame: local ENU (x east, y north), metres; speeds in m/s, times in s.
version: 1
name: two-crossings
seed: 0
terrain: null             # embedded default city
defaults:
  vehicle_class: fixed-wing-small
  cruise_speed_mps: 15
  exclusion_radius_m: 3
  altitude_m: 150
vehicles:
  - id: uav1              # 240 m to A at 15 m/s, after a 4 s wait
    start: [-438.8, -214.1]
    goal: [-89.8, 415.6]
    departure_s: 4
  - id: uav2              # 240 m to A at 12 m/s
    vehicle_class: multirotor-delivery
    cruise_speed_mps: 12
    start: [-532.4, 112.2]
    goal: [412.2, -411.4]
  - id: uav3              # 120 m to B at 20 m/s, after a 14 s wait
    vehicle_class: fixed-wing-agile
    cruise_speed_mps: 20
    start: [419.4, 179.1]
    goal: [70.4, -450.6]
    departure_s: 14
  - id: uav4              # 300 m to B at 15 m/s, turns south at the next avenue
    start: [623.6, -71.3]
    waypoints: [[116.4, 209.9], [-155.1, -279.9]]
