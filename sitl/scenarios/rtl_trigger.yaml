name: rtl_trigger
description: the vehicle hovers away from the pad; after 3 s the pilot (or a failsafe) commands RTL, and the waiting daemon takes over near the pad
seed: 9
start: {north_m: -14, east_m: 9, height_m: 12, heading_deg: 0}
pilot:
  - {after_s: 3.0, while_mode: HOLD, set_mode: RTL}
# descent.speed_gain_per_s: twice the default, to keep the test suite short (precision is not what this tests)
mission_overrides: [approach.altitude_m=12, descent.speed_gain_per_s=0.5]
