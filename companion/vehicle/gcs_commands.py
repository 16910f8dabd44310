"""Commands from the ground station to the companion (trigger.when: command), over pymavlink.

The companion's MAVSDK link heartbeats as MAV_TYPE_ONBOARD_CONTROLLER, component 195, so that is
the component a ground station addresses; the autopilot routes the COMMAND_LONG to us and our
COMMAND_ACK back. A command that cannot be acted on (the vehicle is not flying) is DENIED.
"""

from __future__ import annotations

import logging
import threading
import time

from .mavlink2 import BackgroundLink, mavlink, open_side_connection

log = logging.getLogger(__name__)

COMPANION_COMPONENT = 195  # MAVSDK's onboard-computer component id, the one the GCS lists
LISTENER_COMPONENT = 198
HEARTBEAT_PERIOD_S = 1.0


class CommandListener(BackgroundLink):
    def __init__(self, url: str | None, command: int, can_accept, system_id: int = 1, link=None):
        """can_accept(): (True, "") when the landing can start, else (False, why)."""
        self.url = url
        self.command = command
        self.can_accept = can_accept
        self.system_id = system_id
        self.accepted = threading.Event()
        self.received: list[tuple[float, int, int, int]] = []  # (t, from system, from component, result)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.conn = None
        self.link = link

    def open(self) -> None:
        self.conn = open_side_connection(self.url, self.link, LISTENER_COMPONENT, "command", ("COMMAND_LONG",),
                                         system_id=self.system_id)
        self._thread = threading.Thread(target=self._run, name="gcs-commands", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:  # so that the autopilot knows where to route to
                self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                             mavlink.MAV_STATE_ACTIVE)
                next_hb = now + HEARTBEAT_PERIOD_S
            msg = self.conn.recv_match(type="COMMAND_LONG", blocking=True, timeout=0.1)
            if msg is None or msg.command != self.command or msg.target_component not in (0, COMPANION_COMPONENT):
                continue
            if msg.target_system not in (0, self.system_id):
                continue
            ok, why = self.can_accept()
            result = mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED
            # Answer as the component that was addressed.
            self.conn.mav.srcComponent = COMPANION_COMPONENT
            self.conn.mav.command_ack_send(self.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
            self.conn.mav.srcComponent = LISTENER_COMPONENT
            self.received.append((time.monotonic(), msg.get_srcSystem(), msg.get_srcComponent(), result))
            log.info("ground station command %d from %d/%d: %s", self.command, msg.get_srcSystem(),
                     msg.get_srcComponent(), "accepted" if ok else f"denied ({why})")
            if ok:
                self.accepted.set()
