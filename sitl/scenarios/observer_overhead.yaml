name: observer_overhead
description: the vehicle hovers 20 m above the ground node, a little off its axis; the node reports it as ADSB_VEHICLE
seed: 6
time_limit_s: 8
start: {north_m: 2.0, east_m: -3.0, height_m: 20.3}
gps: {drift_sigma_m: 0.0, noise_m: 0.0}
ground_node:
  north_m: 0.0
  east_m: 0.0
  height_m: 0.3
