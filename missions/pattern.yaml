# Pattern-pad mission: the A-YOLOX paper's nested square-and-circle pad (1.0 m), found by the shipped
# A-YOLOX detector from 30 m, aligned on its triangle's heading, landed on the apex.
name: pattern
vehicle: ../config/vehicle_quad.yaml
camera: ../config/camera_sim.yaml
pad:
  type: pattern
  latitude_deg: 47.3978320
  longitude_deg: 8.5457270
  heading_deg: 30
  pattern:
    size_m: 1.0
approach:
  altitude_m: 30
  speed_m_s: 5
fallback: land
