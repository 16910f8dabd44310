name: person_stays
description: a person walks onto the pad during the descent and stays; the hold times out (8 s here) and the vehicle is handed to the fallback
seed: 12
time_limit_s: 150
start: {north_m: -3, east_m: 2, height_m: 10, heading_deg: 0}
obstacles:
  - kind: person
    appears_below_height_m: 8.0
    speed_m_s: 1.2
    path:
      - {north_m: -0.2, east_m: 4.5}
      - {north_m: -0.2, east_m: 0.1}
detector: {miss_probability: 0.1, false_alarms_per_frame: 0.02}
# The control logic on the simulator's ground-truth detector; `--set safety.obstacles.source=model`
# flies the same scenario on the shipped model (which sees this person only from about 5 m down).
mission_overrides: [safety.obstacles.source=ground_truth, safety.hold_timeout_s=8, approach.altitude_m=10]
