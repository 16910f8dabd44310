name: pilot_takeover
description: the pilot switches to POSCTL at 6 m during the descent; the companion must let go at once
seed: 5
start: {north_m: -6, east_m: 4, height_m: 12, heading_deg: 0}
pilot:
  - {below_height_m: 6.0, while_mode: OFFBOARD, set_mode: POSCTL}
mission_overrides: [approach.altitude_m=12]
