name: pad_not_in_view
description: the pad lies 16 m from its surveyed position, out of view on arrival; the search finds it
seed: 3
start: {north_m: -12, east_m: 6, height_m: 14, heading_deg: 0}
# descent.speed_gain_per_s: twice the default, to keep the test suite short (the search is what this tests)
mission_overrides: [approach.altitude_m=14, descent.speed_gain_per_s=0.5]
pad: {survey_error_north_m: 9.0, survey_error_east_m: 13.0}
