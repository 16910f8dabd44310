# PX4's own precision landing (AUTO.PRECLAND) on the demo's ArUco pad: the companion finds the pad
# below and streams LANDING_TARGET; PX4 flies. Start with the vehicle above the pad (flying
# there is the autopilot's job: a mission, RTL). See the README's PX4 parameter checklist.
name: precland-px4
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
control: landing_target
landing_target:
  dialect: px4
fallback: land
