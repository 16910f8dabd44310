name: rtl_trigger
description: the vehicle hovers away from the pad; after 3 s the pilot (or a failsafe) commands RTL, and the waiting daemon takes over near the pad
seed: 9
start: {north_m: -20, east_m: 12, height_m: 15, heading_deg: 0}
pilot:
  - {after_s: 3.0, while_mode: HOLD, set_mode: RTL}
