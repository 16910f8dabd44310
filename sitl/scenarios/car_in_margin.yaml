name: car_in_margin
description: a car parked along the pad's side, 0.2 m from its edge (inside the 0.5 m safety margin); the vehicle must hold and never land
seed: 16
time_limit_s: 120
start: {north_m: -3, east_m: 2, height_m: 10, heading_deg: 0}
obstacles:
  # Parallel to the demo pad (heading 30 deg), off its right side (bearing 120 deg):
  # pad half-side 0.6 m + 0.2 m + half the car's 1.8 m width = 1.7 m from the pad's centre.
  - kind: car
    heading_deg: 30
    path:
      - {north_m: -0.85, east_m: 1.472}
detector: {miss_probability: 0.1, false_alarms_per_frame: 0.02}
mission_overrides: [safety.obstacles.source=ground_truth, safety.hold_timeout_s=8, approach.altitude_m=10]
