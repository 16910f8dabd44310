name: moving_pad
description: the pad is on a vehicle moving east at 0.5 m/s; the estimator follows it and the vehicle lands on it
seed: 8
start: {north_m: -6, east_m: 2, height_m: 12, heading_deg: 0}
pad: {velocity_north_m_s: 0.0, velocity_east_m_s: 0.5}
# descent.speed_gain_per_s: twice the default, to keep the test suite short (precision is not what this tests)
# estimation.pad_motion: the pad is on a vehicle (the estimator's default is a fixed pad).
mission_overrides: [approach.altitude_m=12, descent.speed_gain_per_s=0.5, estimation.pad_motion=moving]
