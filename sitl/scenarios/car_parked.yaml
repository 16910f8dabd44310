name: car_parked
description: a car parked along the pad's side, 1 m outside the 0.5 m safety margin; seen and tracked, but no hold
seed: 13
start: {north_m: -3, east_m: 2, height_m: 10, heading_deg: 0}
obstacles:
  # Parallel to the demo pad (heading 30 deg), off its right side (bearing 120 deg):
  # pad half-side 0.6 m + margin 0.5 m + 1 m clearance + half the car's 1.8 m width = 3.0 m.
  - kind: car
    heading_deg: 30
    path:
      - {north_m: -1.5, east_m: 2.598}
detector: {miss_probability: 0.1, false_alarms_per_frame: 0.02}
mission_overrides: [safety.obstacles.source=ground_truth, approach.altitude_m=10]
