name: link_drop
description: the MAVLink link goes silent for 5 s as the vehicle descends through 6 m; the autopilot's offboard-loss failsafe holds, the companion resumes (or falls back, per mission) when it is back
seed: 16
start: {north_m: -3, east_m: 2, height_m: 10, heading_deg: 0}
link_drops:
  - {below_height_m: 6.0, duration_s: 5.0}
# descent.speed_gain_per_s: twice the default, to keep the test suite short (precision is not what this tests)
mission_overrides: [approach.altitude_m=10, descent.speed_gain_per_s=0.5]
