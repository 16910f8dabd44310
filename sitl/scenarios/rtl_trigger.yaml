name: rtl_trigger
description: the vehicle hovers away from the pad; after 3 s the pilot (or a failsafe) commands RTL, and the waiting daemon takes over near the pad
seed: 9
start: {north_m: -14, east_m: 9, height_m: 12, heading_deg: 0}
pilot:
  - {after_s: 3.0, while_mode: HOLD, set_mode: RTL}
mission_overrides: [approach.altitude_m=12]
