name: pilot_hold_link_drop
description: the MAVLink link goes silent for 5 s at 6 m and the pilot selects HOLD meanwhile (by RC); when the link is back the companion must leave the vehicle in the pilot's HOLD, even with link.after_outage resume
seed: 22
start: {north_m: -3, east_m: 2, height_m: 10, heading_deg: 0}
link_drops:
  - {below_height_m: 6.0, duration_s: 5.0}
pilot:
  - {while_mode: OFFBOARD, during_link_drop: true, set_mode: HOLD}
mission_overrides: [approach.altitude_m=10, descent.speed_gain_per_s=0.5, link.after_outage=resume]
