# Issue #27's fault campaign: the hard mix with faults drawn into the landings. Every landing must
# end on the pad, in a declared fallback or in the pilot's hands, and none may be unsafe.
# `companion campaign --spec sitl/campaigns/faults.yaml --workers 1`
name: faults
description: the hard mix (ArUco from 20 m) with link drops, pilot takeovers in any phase, camera faults (black, white, frozen, garbage, cut-short, slow frames), GPS glitches, EKF resets, rangefinder dropouts and spikes, and battery failsafes
seed: 2027
landings: 200
scenario: calm
missions:
  - mission: ../../missions/demo.yaml
conditions:
  start.height_m: {value: 20}
  mission.approach.altitude_m: {value: 20}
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
  camera.latency_s: {uniform: [0.1, 0.2]}
faults:
  - {kind: link_drop, probability: 0.13, params: {duration_s: {uniform: [0.5, 6]}, below_height_m: {uniform: [0.5, 18]}}}
  - {kind: pilot_takeover, probability: 0.07, params: {mode: {choice: [POSCTL, HOLD, LAND, RTL]}, below_height_m: {uniform: [0.5, 18]}}}
  # ... and in any phase, from the flight home on
  - {kind: pilot_takeover, probability: 0.07, params: {mode: {choice: [POSCTL, HOLD, LAND, RTL]}, below_height_m: {value: 100}, after_s: {uniform: [2, 35]}}}
  - {kind: camera_black, probability: 0.13, params: {duration_s: {uniform: [0.3, 4]}, below_height_m: {uniform: [0.5, 18]}}}
  - {kind: camera_white, probability: 0.13, params: {duration_s: {uniform: [0.3, 4]}, below_height_m: {uniform: [0.5, 18]}}}
  - {kind: camera_freeze, probability: 0.13, params: {duration_s: {uniform: [0.3, 4]}, below_height_m: {uniform: [0.5, 18]}}}
  - {kind: camera_garbage, probability: 0.13, params: {duration_s: {uniform: [0.3, 4]}, below_height_m: {uniform: [0.5, 18]}}}
  - {kind: camera_truncated, probability: 0.13, params: {duration_s: {uniform: [0.3, 4]}, below_height_m: {uniform: [0.5, 18]}}}
  - {kind: camera_slow, probability: 0.13, params: {duration_s: {uniform: [1, 6]}, below_height_m: {uniform: [0.5, 18]}}}
  - {kind: gps_glitch, probability: 0.13, params: {jump_m: {uniform: [2, 10]}, duration_s: {uniform: [0.5, 5]}, below_height_m: {uniform: [0.5, 18]}}}
  - {kind: ekf_reset, probability: 0.13, params: {jump_m: {uniform: [0.5, 5]}, below_height_m: {uniform: [0.5, 18]}}}
  - {kind: rangefinder_dropout, probability: 0.13, params: {duration_s: {uniform: [0.5, 5]}, below_height_m: {uniform: [0.3, 10]}}}
  - {kind: rangefinder_spikes, probability: 0.13, params: {duration_s: {uniform: [0.5, 5]}, below_height_m: {uniform: [0.3, 10]}}}
  - {kind: battery_failsafe, probability: 0.13, params: {action: {choice: [RTL, LAND]}, after_s: {uniform: [2, 40]}}}
