name: observer_heights
description: a drone climbs over the ground node and hovers at 5 to 60 m; the node measures its height
seed: 5
time_limit_s: 120
start:
  north_m: 400.0       # the landing vehicle hovers far away, out of the node's view
  east_m: 0.0
  height_m: 20.0
ground_node:
  north_m: 0.0
  east_m: 0.0
  height_m: 0.3
intruders:
  - speed_m_s: 6.0
    appears_after_s: 5.0   # the node is up and running by then
    path:
      - {north_m: 1.0, east_m: 1.5, height_m: 5.3, wait_s: 3.0}
      - {north_m: -1.5, east_m: 2.0, height_m: 10.3, wait_s: 3.0}
      - {north_m: 2.0, east_m: -2.5, height_m: 15.3, wait_s: 3.0}
      - {north_m: -3.0, east_m: -1.0, height_m: 20.3, wait_s: 3.0}
      - {north_m: 3.0, east_m: 4.0, height_m: 25.3, wait_s: 3.0}
      - {north_m: -4.0, east_m: 3.0, height_m: 30.3, wait_s: 3.0}
      - {north_m: 5.0, east_m: -6.0, height_m: 40.3, wait_s: 3.0}
      - {north_m: -8.0, east_m: 6.0, height_m: 50.3, wait_s: 3.0}
      - {north_m: 10.0, east_m: 8.0, height_m: 60.3, wait_s: 3.0}
