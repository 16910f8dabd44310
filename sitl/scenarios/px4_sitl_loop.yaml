name: px4_sitl_loop
description: as px4_sitl, with PX4 v1.16 SIH's own horizontal velocity loop (fitted on ten landings against SIH's truth) - it follows a setpoint step in about 0.9 s, where the fake's default follows in 0.3 s; here the vehicle swings about the pad over the last metre as it did on PX4
seed: 11
start: {north_m: -12, east_m: 10, height_m: 15, heading_deg: 0}
gps:
  # PX4 EKF2 against SIH's truth, fitted: see sitl/px4/README.md
  wander_sigma_m: 0.19
  wander_tau_s: 2.3
  wander_sigma_down_m: 0.39
  wander_tau_down_s: 4.2
  velocity_error_sigma_m_s: 0.2
  velocity_error_tau_s: 5.0
  velocity_error_sigma_down_m_s: 0.19
  velocity_error_tau_down_s: 6.0
  # EKF2's roll and pitch against SIH's truth: 13-38 mrad rms per axis, wandering over seconds
  tilt_error_sigma_mrad: 25
  tilt_error_tau_s: 7.0
autopilot:
  clock_rate: 0.99
  heartbeat_rate_hz: 1.0
  heartbeat_rate_settable: false
  land_detector: px4
mission_overrides: [approach.altitude_m=15]
airframe:
  # PX4 v1.16 SIH's horizontal velocity loop, fitted on ten landings against SIH's truth
  # (2026-12-24): acceleration 1.0/s x (setpoint - its velocity estimate), drag 0.25/s; a slow
  # integrator holds the setpoint. 63 % of a step in 0.9 s (the fake's default: 0.3 s).
  velocity_gain_per_s: 1.0
  velocity_integral_per_s2: 0.4
  drag_per_s: 0.25
