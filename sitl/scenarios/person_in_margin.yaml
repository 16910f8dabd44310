name: person_in_margin
description: a person stands beside the pad, inside its 0.5 m safety margin, from the start; the vehicle must hold from the approach height and never land
seed: 15
time_limit_s: 120
start: {north_m: -3, east_m: 2, height_m: 10, heading_deg: 0}
obstacles:
  # Across the demo pad's heading (30 deg), 1.1 m from its centre (bearing 300 deg): the body
  # (0.5 m wide) reaches to 0.25 m from the pad's edge; the 0.6 m footprint the safety metrics use
  # reaches to 0.2 m from it.
  - kind: person
    size_m: [0.6, 0.6]
    path:
      - {north_m: 0.55, east_m: -0.953}
detector: {miss_probability: 0.1, false_alarms_per_frame: 0.02}
mission_overrides: [safety.obstacles.source=ground_truth, safety.hold_timeout_s=8, approach.altitude_m=10]
