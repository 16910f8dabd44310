"""A camera for `companion run` against any autopilot simulator: frames rendered from the vehicle
pose the autopilot itself reports over MAVLink (`--camera render:mavlink`).

PX4 SITL (e.g. the SIH quadrotor) or ArduPilot SITL then needs no Gazebo world with an ArUco
pad: this source asks for LOCAL_POSITION_NED and ATTITUDE at 50 Hz (SET_MESSAGE_INTERVAL) on a
connection of its own, reads HOME_POSITION to place the mission's pad in the local frame, and
renders the pad (and any scripted obstacles of a scenario file) through the mission's camera
model at 30 FPS. Each frame is stamped with the pose's time on the autopilot's clock
(time_boot_ms), mapped onto this machine's clock by the smallest seen offset (the least delayed
message), so the landing's latency compensation sees the true age of each view. Nothing here
reads a simulator's internals: only MAVLink.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from companion.camera import CameraModel  # noqa: E402
from companion.config import LoadedMission  # noqa: E402
from companion.geometry import geodetic_to_ned  # noqa: E402
from companion.pads import pad_geometry_of  # noqa: E402
from companion.sensors.frames import FrameSource, FrameSourceError  # noqa: E402

from .obstacles import ObstacleWorld  # noqa: E402
from .render import SceneRenderer, camera_pose  # noqa: E402

log = logging.getLogger(__name__)
mavlink = mavutil.mavlink

POSE_RATE_HZ = 50.0
FPS = 30.0
COMPONENT_ID = 100  # MAV_COMP_ID_CAMERA
START_TIMEOUT_S = 15.0
NOISE_SIGMA = 2.0


class MavlinkRenderSource(FrameSource):
    name = "render:mavlink"

    def __init__(self, url: str, loaded: LoadedMission, scenario=None, seed: int = 0):
        super().__init__()
        self.url = url
        self.loaded = loaded
        self.scenario = scenario
        self.camera = CameraModel.from_config(loaded.camera)
        self.pad = pad_geometry_of(loaded.mission.pad)
        self.mount = loaded.vehicle.camera_mount
        self.rng = np.random.default_rng(seed)
        self.conn = None
        self._lock = threading.Lock()
        self._pos: tuple[float, np.ndarray] | None = None  # (autopilot time s, NED)
        self._att: tuple[float, float, float, float] | None = None  # (autopilot time s, roll, pitch, yaw)
        self._home = None
        self._offset = math.inf  # local monotonic - autopilot time, smallest seen
        self._rx_thread: threading.Thread | None = None
        self._renderer: SceneRenderer | None = None
        self._world: ObstacleWorld | None = None
        self._next = 0.0
        self._boot: float | None = None
        self._frames = 0
        # A small bank of sensor noise, cycled (drawing it per frame costs more than rendering).
        shape = (self.camera.height, self.camera.width, 3)
        self._noise = [self.rng.normal(0.0, NOISE_SIGMA, shape).astype(np.int16) for _ in range(4)]

    # ------------------------------------------------------------------ MAVLink side

    def _open(self) -> None:
        try:
            self.conn = mavutil.mavlink_connection(self.url, source_system=1, source_component=COMPONENT_ID)
        except Exception as exc:
            raise FrameSourceError(f"camera '{self.name}': cannot open '{self.url}': {exc}") from None
        self._rx_thread = threading.Thread(target=self._receive, name="render-mavlink-rx", daemon=True)
        self._rx_thread.start()
        deadline = time.monotonic() + START_TIMEOUT_S
        next_request = 0.0
        while self._home is None or self._pos is None or self._att is None:
            now = time.monotonic()
            if now > deadline:
                raise FrameSourceError(f"camera '{self.name}': no pose and home position from '{self.url}' "
                                       f"within {START_TIMEOUT_S:.0f} s")
            if now >= next_request:
                self._request_streams()
                next_request = now + 1.0
            time.sleep(0.05)
        lat, lon, alt = self._home
        pad = self.loaded.mission.pad
        pad_ned = geodetic_to_ned(pad.latitude_deg, pad.longitude_deg, alt, (lat, lon, alt))
        obstacles = self.scenario.obstacles if self.scenario is not None else ()
        self._renderer = SceneRenderer(self.camera, self.pad, pad_ned[:2], math.radians(pad.heading_deg), obstacles=obstacles)
        self._world = ObstacleWorld(obstacles, pad_ned) if obstacles else None
        self._boot = time.monotonic()

    def _request_streams(self) -> None:
        m = self.conn.mav
        m.heartbeat_send(mavlink.MAV_TYPE_CAMERA, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
        for msg_id, hz in ((mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, POSE_RATE_HZ),
                           (mavlink.MAVLINK_MSG_ID_ATTITUDE, POSE_RATE_HZ)):
            m.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0)
        m.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)

    def _receive(self) -> None:
        last_hb = 0.0
        while not self._stop.is_set():
            msg = self.conn.recv_match(type=["LOCAL_POSITION_NED", "ATTITUDE", "HOME_POSITION"], blocking=True, timeout=0.1)
            now = time.monotonic()
            if now - last_hb > 1.0:
                self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_CAMERA, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                             mavlink.MAV_STATE_ACTIVE)
                last_hb = now
            if msg is None or msg.get_srcComponent() != 1:
                continue
            kind = msg.get_type()
            with self._lock:
                if kind == "HOME_POSITION":
                    self._home = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
                    continue
                t_ap = msg.time_boot_ms * 1e-3
                self._offset = min(self._offset, now - t_ap)
                if kind == "LOCAL_POSITION_NED":
                    self._pos = (t_ap, np.array([msg.x, msg.y, msg.z]))
                else:
                    self._att = (t_ap, msg.roll, msg.pitch, msg.yaw)

    # ------------------------------------------------------------------ frames

    def _capture(self):
        now = time.monotonic()
        if now < self._next:
            time.sleep(self._next - now)
        self._next = max(self._next + 1.0 / FPS, time.monotonic())
        with self._lock:
            pos, att, offset = self._pos, self._att, self._offset
        if not self._rx_thread.is_alive():
            raise FrameSourceError(f"camera '{self.name}': the MAVLink receiver stopped")
        t_pose = max(pos[0], att[0])
        stamp = t_pose + offset  # the pose's time on this machine's clock
        pose = camera_pose(pos[1], att[1], att[2], att[3], self.mount.offset_frd_m, self.mount.yaw_deg)
        states = None
        if self._world is not None:
            self._world.step(stamp, -float(pos[1][2]), stamp - self._boot)
            states = self._world.state(stamp)
        img = self._renderer.render(pose, None, states)
        self._frames += 1
        noisy = img.astype(np.int16) + self._noise[self._frames % len(self._noise)]
        return np.clip(noisy, 0, 255).astype(np.uint8), stamp

    def _close(self) -> None:
        if self.conn is not None:
            self.conn.close()
