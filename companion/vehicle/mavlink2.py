"""pymavlink, speaking MAVLink 2 (extension fields: LANDING_TARGET's position, COMMAND_ACK's
target). pymavlink picks the protocol version when first imported, from MAVLINK20."""

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

mavlink = mavutil.mavlink

__all__ = ["BackgroundLink", "mavlink", "mavutil"]


class BackgroundLink:
    """A pymavlink connection served by a thread of its own (the side links beside MAVSDK):
    subclasses set `conn`, `_stop` and `_thread`; close() stops the thread, then the connection."""

    conn = None
    _thread = None

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self.conn is not None:
            self.conn.close()
