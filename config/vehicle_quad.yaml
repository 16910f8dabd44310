# A 450-class quadcopter with a downward camera 10 cm ahead of the centre.
name: quad-450
camera_mount:
  offset_frd_m: [0.10, 0.0, -0.05]
  yaw_deg: 0
max_horizontal_speed_m_s: 5.0
max_climb_speed_m_s: 2.0
max_descent_speed_m_s: 2.0
max_yaw_rate_deg_s: 45
# Time constant of the autopilot's horizontal velocity loop (s), for the gust rejection: the time
# a velocity step takes to reach 63 % in a flight log; about 1 / MPC_XY_VEL_P_ACC on PX4.
velocity_response_s: 0.4
