name: latency_150ms
description: camera frames arrive 150 ms (+-30 ms) after capture, light gusty wind; the estimator must use capture times
seed: 7
start: {north_m: -8, east_m: 6, height_m: 15, heading_deg: 0}
wind: {speed_m_s: 3.0, from_direction_deg: 200, gust_sigma_m_s: 0.6, gust_tau_s: 4.0}
camera:
  latency_s: 0.15
  jitter_s: 0.03
mission_overrides: [approach.altitude_m=15]
