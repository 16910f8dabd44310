"""What starts a landing (mission `trigger.when`): at once, the autopilot's RTL near the pad, or
a ground station's command. One small interface, LandingTrigger; the state machine waits on
whichever the mission names and commands nothing meanwhile."""

from __future__ import annotations

import asyncio
import logging
import math
from typing import Protocol

from ..config import PadConfig, TriggerConfig
from ..geometry import geodetic_to_ned

log = logging.getLogger("companion.landing")

POLL_S = 0.1


class TriggerError(Exception):
    """The trigger cannot be waited on (a connection it needs is missing)."""


class LandingTrigger(Protocol):
    waiting_for: str
    """What the landing waits for, as the WAIT_TRIGGER transition says it ("" : nothing)."""

    async def open(self) -> None: ...

    async def wait(self, stop_requested) -> bool:
        """Until the trigger fires (True) or stop_requested (an asyncio.Event, or None) is set (False)."""
        ...

    def close(self) -> None: ...


class NowTrigger:
    waiting_for = ""

    async def open(self) -> None:
        return None

    async def wait(self, stop_requested) -> bool:
        return True

    def close(self) -> None:
        return None


def _stopped(stop_requested) -> bool:
    return stop_requested is not None and stop_requested.is_set()


class RtlTrigger:
    """The autopilot is returning (RTL) within `within_m` of the pad; read from telemetry only."""

    def __init__(self, cfg: TriggerConfig, pad: PadConfig, link):
        self.cfg, self.pad, self.link = cfg, pad, link
        self.waiting_for = f"waiting for RTL within {cfg.within_m:.0f} m of the pad"

    async def open(self) -> None:
        return None

    async def wait(self, stop_requested) -> bool:
        while not _stopped(stop_requested):
            t = self.link.telemetry
            if t.flight_mode == "RETURN_TO_LAUNCH" and t.armed and math.isfinite(t.latitude_deg):
                rel = geodetic_to_ned(self.pad.latitude_deg, self.pad.longitude_deg, t.absolute_altitude_m,
                                      (t.latitude_deg, t.longitude_deg, t.absolute_altitude_m))
                if math.hypot(rel[0], rel[1]) <= self.cfg.within_m:
                    log.info("trigger: RTL %.0f m from the pad", math.hypot(rel[0], rel[1]))
                    return True
            await asyncio.sleep(POLL_S)
        return False

    def close(self) -> None:
        return None


class CommandTrigger:
    """The ground station's COMMAND_LONG `command`, addressed to the companion and ACKed (DENIED
    while the vehicle is not flying)."""

    def __init__(self, cfg: TriggerConfig, link):
        self.cfg, self.link = cfg, link
        self.waiting_for = f"waiting for the ground station's command {cfg.command}"
        self.listener = None

    async def open(self) -> None:
        from ..vehicle.gcs_commands import CommandListener
        from ..vehicle.landing_target import pymavlink_url

        # The ground station is another MAVLink system: MAVSDK's connection to the autopilot does
        # not pass its messages on, so this needs a connection of its own.
        url = self.cfg.command_url or pymavlink_url(self.link.url)
        if url is None:
            raise TriggerError("trigger.when: command needs trigger.command_url for this MAVSDK URL")
        self.listener = CommandListener(url, self.cfg.command, self._can_accept)
        await asyncio.to_thread(self.listener.open)

    def _can_accept(self):
        t = self.link.telemetry
        if not t.armed or t.landed_state == "ON_GROUND":
            return False, "vehicle is not flying"
        return True, ""

    async def wait(self, stop_requested) -> bool:
        while not self.listener.accepted.is_set():
            if _stopped(stop_requested):
                return False
            await asyncio.sleep(POLL_S)
        log.info("trigger: ground station command %d", self.cfg.command)
        return True

    def close(self) -> None:
        if self.listener is not None:
            self.listener.close()


def trigger_of(cfg: TriggerConfig, pad: PadConfig, link) -> LandingTrigger:
    if cfg.when == "rtl":
        return RtlTrigger(cfg, pad, link)
    if cfg.when == "command":
        return CommandTrigger(cfg, link)
    return NowTrigger()
