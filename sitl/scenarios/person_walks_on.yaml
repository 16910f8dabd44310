name: person_walks_on
description: a person walks onto the pad while the vehicle descends through 6 m, stands there 3 s and walks off
seed: 11
start: {north_m: -3, east_m: 2, height_m: 10, heading_deg: 0}
obstacles:
  - kind: person
    appears_below_height_m: 8.3
    speed_m_s: 1.2
    path:
      - {north_m: 0.3, east_m: 4.5}
      - {north_m: 0.3, east_m: 0.2, wait_s: 3.0}
      - {north_m: 0.3, east_m: -4.5}
    leaves: true
detector: {miss_probability: 0.1, false_alarms_per_frame: 0.02}
# The control logic on the simulator's ground-truth detector; `--set safety.obstacles.source=model`
# flies the same scenario on the shipped model (which sees this person only from about 5 m down).
mission_overrides: [safety.obstacles.source=ground_truth, approach.altitude_m=10]
