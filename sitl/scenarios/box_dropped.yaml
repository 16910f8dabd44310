name: box_dropped
description: a cardboard box (no detector class covers it) lands on the pad as the vehicle passes 5 m; picked up 5 s later
seed: 14
start: {north_m: -3, east_m: 2, height_m: 10, heading_deg: 0}
obstacles:
  - kind: box
    appears_below_height_m: 5.0
    path:
      - {north_m: 0.15, east_m: -0.2, wait_s: 5.0}
    leaves: true
mission_overrides: [approach.altitude_m=10]
