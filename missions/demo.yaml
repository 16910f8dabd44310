# Demo mission: a 1.2 m ArUco pad near the simulator's home, approached at 20 m.
name: demo
vehicle: ../config/vehicle_quad.yaml
camera: ../config/camera_sim.yaml
pad:
  type: aruco
  latitude_deg: 47.3978320
  longitude_deg: 8.5457270
  heading_deg: 30
  aruco:
    dictionary: DICT_4X4_50
    size_m: 1.2
approach:
  altitude_m: 20
  speed_m_s: 5
fallback: land
