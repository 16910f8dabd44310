name: calm
description: calm air, accurate GPS; the vehicle returns from 20 m and lands
seed: 1
start: {north_m: -25, east_m: 15, height_m: 20, heading_deg: 0}
