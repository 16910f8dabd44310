name: short_calm
description: calm air, starting 12 m up close to the pad (a shorter landing, for tests)
seed: 6
start: {north_m: -6, east_m: 4, height_m: 12, heading_deg: 0}
mission_overrides: [approach.altitude_m=12]
