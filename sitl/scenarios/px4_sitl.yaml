name: px4_sitl
description: calm air with the autopilot behaving as PX4 v1.16 SIH SITL did on a loaded 2-core machine (sitl/px4) - an EKF position that wanders 0.2 m within seconds, a velocity 0.2 m/s off for seconds, roll and pitch 25 mrad off, a clock 1 % slow, a 1 Hz heartbeat and PX4's land detector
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
