name: gcs_command
description: the vehicle hovers near the pad; the daemon waits until the ground station sends the landing command (MAV_CMD_USER_1 to the companion), ACKs it and lands
seed: 15
start: {north_m: -6, east_m: 4, height_m: 12, heading_deg: 0}
# descent.speed_gain_per_s: twice the default, to keep the test suite short (precision is not what this tests)
mission_overrides: [trigger.when=command, approach.altitude_m=12, descent.speed_gain_per_s=0.5]
