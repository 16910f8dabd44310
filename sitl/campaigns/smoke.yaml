# Four short landings with faults, for CI and for a first try (`companion campaign --spec
# sitl/campaigns/smoke.yaml`): the machinery end to end, not a figure.
name: smoke
description: four short ArUco landings from 12 m, light wind, one of them with a link drop and one with a pilot takeover
seed: 8
landings: 4
scenario: short_calm
missions:
  - mission: ../../missions/demo.yaml
conditions:
  start.distance_m: {uniform: [4, 8]}
  start.bearing_deg: {uniform: [0, 360]}
  mission.pad.heading_deg: {uniform: [0, 360]}
  wind.speed_m_s: {uniform: [0, 3]}
  wind.from_direction_deg: {uniform: [0, 360]}
faults:
  - {kind: link_drop, probability: 0.3, params: {duration_s: {value: 2.0}, below_height_m: {uniform: [3, 8]}}}
  - {kind: pilot_takeover, probability: 0.3, params: {mode: {value: HOLD}, below_height_m: {uniform: [3, 8]}}}
