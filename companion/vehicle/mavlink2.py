"""pymavlink, speaking MAVLink 2 (extension fields: LANDING_TARGET's position, COMMAND_ACK's
target). pymavlink picks the protocol version when first imported, from MAVLINK20."""

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

mavlink = mavutil.mavlink

__all__ = ["mavlink", "mavutil"]
