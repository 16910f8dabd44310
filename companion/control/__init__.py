"""Control: turns the target estimate into velocity and yaw setpoints."""
