name: windy_gps_bias
description: wind 5 m/s from the west with gusts (Dryden-like at low height, sigma 1 m/s, 4 s), GPS biased 3 m, changing light
seed: 2
start: {north_m: -12, east_m: 8, height_m: 14, heading_deg: 0}
wind: {speed_m_s: 5.0, from_direction_deg: 270, gust_sigma_m_s: 1.0, gust_tau_s: 4.0}
gps: {bias_north_m: 2.1, bias_east_m: -2.1, drift_sigma_m: 0.05, drift_tau_s: 60, noise_m: 0.01}
camera:
  noise_sigma: 4.0
  blur_sigma_px: 0.6
  lighting: {gain_min: 0.55, gain_max: 1.25, period_s: 15}
mission_overrides: [approach.altitude_m=14]
