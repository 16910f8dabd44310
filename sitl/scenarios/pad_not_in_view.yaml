name: pad_not_in_view
description: the pad lies 16 m from its surveyed position, out of view on arrival; the search finds it
seed: 3
start: {north_m: -12, east_m: 6, height_m: 20, heading_deg: 0}
pad: {survey_error_north_m: 9.0, survey_error_east_m: 13.0}
