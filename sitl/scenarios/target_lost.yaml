name: target_lost
description: the camera goes blind for 3 s at 5 m during the descent; the vehicle climbs, finds the pad again and lands
seed: 4
start: {north_m: -8, east_m: 6, height_m: 12, heading_deg: 0}
camera:
  faults:
    - {kind: black, below_height_m: 5.0, duration_s: 3.0}
# descent.speed_gain_per_s: twice the default, to keep the test suite short (precision is not what this tests)
mission_overrides: [approach.altitude_m=12, descent.speed_gain_per_s=0.5]
