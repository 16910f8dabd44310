name: precland_above
description: hovering 6 m above the pad, light wind; for the autopilot's own precision landing on LANDING_TARGET
seed: 21
start: {north_m: 1.5, east_m: -1.0, height_m: 6, heading_deg: 30}
wind: {speed_m_s: 2.0, from_direction_deg: 250, gust_sigma_m_s: 0.3, gust_tau_s: 3.0}
mission_overrides: [control=landing_target]
