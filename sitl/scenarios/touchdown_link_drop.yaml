name: touchdown_link_drop
description: the MAVLink link goes silent for 1.5 s as the vehicle commits to the touchdown (0.4 m); it comes down during the outage, and the companion must end the landing there (no retry, no climb, no OFFBOARD)
seed: 21
start: {north_m: -3, east_m: 2, height_m: 10, heading_deg: 0}
link_drops:
  - {below_height_m: 0.4, duration_s: 1.5}
# descent.speed_gain_per_s: twice the default, to keep the test suite short (precision is not what this tests)
mission_overrides: [approach.altitude_m=10, descent.speed_gain_per_s=0.5]
