name: intruder_crosses
description: a ground node by the pad sees another drone cross over the pad at 14 m while the vehicle descends; the descent holds until it has gone
seed: 21
start: {north_m: -3, east_m: 2, height_m: 13, heading_deg: 0}
ground_node:
  north_m: 0.0
  east_m: 3.0        # 3 m east of the pad, looking straight up
  height_m: 0.3
intruders:
  - appears_below_height_m: 9.5
    speed_m_s: 4.0
    path:
      - {north_m: 1.0, east_m: -14.0, height_m: 14.0}
      - {north_m: 1.0, east_m: 18.0, height_m: 14.0}
    leaves: true
# The camera's obstacle checks stay on (ground truth: no obstacles here); the traffic comes from the node.
# descent.speed_gain_per_s: twice the default, to keep the test suite short.
mission_overrides: [safety.obstacles.source=ground_truth, approach.altitude_m=13, descent.speed_gain_per_s=0.5]
