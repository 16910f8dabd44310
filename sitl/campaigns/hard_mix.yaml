# The hard mix of issue #28: both pads in gusty air with GPS bias, camera noise, blur, changing
# light and latency, from a random start and pad heading. 100 landings per pad type (they
# alternate). `companion campaign --spec sitl/campaigns/hard_mix.yaml --workers 1`
name: hard-mix
description: ArUco from 20 m and the pattern pad from 30 m, 8-25 m off, wind 3-7 m/s gusting, GPS bias 1-4 m
seed: 2028
landings: 200
scenario: calm
missions:
  - mission: ../../missions/demo.yaml
    conditions:
      start.height_m: {value: 20}
      mission.approach.altitude_m: {value: 20}
  - mission: ../../missions/pattern.yaml
    conditions:
      start.height_m: {value: 30}
      mission.approach.altitude_m: {value: 30}
conditions:
  start.distance_m: {uniform: [8, 25]}
  start.bearing_deg: {uniform: [0, 360]}
  start.heading_deg: {uniform: [0, 360]}
  mission.pad.heading_deg: {uniform: [0, 360]}
  wind.speed_m_s: {uniform: [3, 7]}
  wind.from_direction_deg: {uniform: [0, 360]}
  wind.gust_sigma_m_s: {uniform: [0.5, 1.5]}
  wind.gust_tau_s: {uniform: [2, 5]}
  gps.bias_m: {uniform: [1, 4]}
  gps.bias_bearing_deg: {uniform: [0, 360]}
  camera.noise_sigma: {uniform: [2, 6]}
  camera.blur_sigma_px: {uniform: [0, 1.2]}
  camera.latency_s: {uniform: [0.1, 0.2]}
  camera.lighting.gain_min: {uniform: [0.55, 0.9]}
  camera.lighting.gain_max: {uniform: [1.0, 1.3]}
  camera.lighting.period_s: {uniform: [8, 30]}
success:
  max_error_m: 0.10
