name: pattern_calm
description: calm air, accurate GPS; the vehicle returns at 30 m to the pattern pad and lands (use with missions/pattern.yaml)
seed: 3
start: {north_m: -8, east_m: 5, height_m: 30, heading_deg: 0}
