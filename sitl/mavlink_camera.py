"""A camera for `companion run` against any autopilot simulator: frames rendered from the
vehicle's pose over MAVLink (`--camera render:mavlink`).

PX4 SITL (e.g. the SIH quadrotor) or ArduPilot SITL then needs no Gazebo world with an ArUco
pad. On a connection of its own, this source renders the mission's pad (and any scripted
obstacles of a scenario file) through the mission's camera model at 30 FPS, from:
- the simulator's ground truth where the autopilot publishes it: PX4 SIH's HIL_STATE_QUATERNION,
  ArduPilot SITL's SIM_STATE. A real camera sees the true pad, so this is the pose to use;
- otherwise the autopilot's own estimate (LOCAL_POSITION_NED + ATTITUDE, with HOME_POSITION's
  local position placing home), with a warning: the pad is then drawn where the estimate puts
  it, which can be decimetres from where it is, and the landing error it implies is not true.
`pose_source` says which was used (the flight record keeps it).

Each frame is stamped with the pose's time on the autopilot's clock, mapped onto this machine's
clock by the smallest offset seen over the last CLOCK_WINDOW_S (the least delayed message): an
autopilot clock that drifts or runs at another rate (PX4's lockstep SITL falls behind the wall
clock on a loaded machine) is followed, so the landing's latency compensation sees the true age
of each view. Nothing here reads a simulator's internals: only MAVLink.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections import deque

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
# Each bin long enough to hold a message that came through undelayed (25 at 50 Hz); the window
# short enough that a change of the clock's rate is followed within seconds.
CLOCK_WINDOW_S = 5.0
CLOCK_BIN_S = 0.5
CLOCK_JUMP_S = 1.0
# How long to listen for a ground-truth pose before falling back to the estimate.
TRUTH_WAIT_S = 2.0
TRUTH_MESSAGES = ("HIL_STATE_QUATERNION", "SIM_STATE")
SIH_GROUND_PARAM = "SIH_LOC_H0"
POSE_SOURCE_TRUTH = "simulator ground truth"
POSE_SOURCE_ESTIMATE = "autopilot estimate"


class ClockMap:
    """Maps an autopilot's clock onto this machine's, following drift and a different rate.

    The offset (local - remote) of the least delayed message is the true one plus nothing; each
    CLOCK_BIN_S bin keeps its smallest offset, and a straight line through the bins of the last
    CLOCK_WINDOW_S gives the offset now: a constant offset, a drift, or a clock that runs at
    another rate (PX4's lockstep SITL clock) are all followed."""

    def __init__(self, window_s: float = CLOCK_WINDOW_S, bin_s: float = CLOCK_BIN_S):
        self.window_s = window_s
        self.bin_s = bin_s
        self._bins: deque[list[float]] = deque()  # [bin start, local time of its minimum, minimum offset]
        self._fit: tuple[float, float] | None = None  # (slope, intercept) or None while too few bins

    def add(self, local_t: float, remote_t: float) -> None:
        off = local_t - remote_t
        if self._bins and local_t - self._bins[-1][0] < self.bin_s:
            last = self._bins[-1]
            if off < last[2]:
                last[1], last[2] = local_t, off
                self._fit = None
            return
        if self._bins and abs(off - self._bins[-1][2]) > CLOCK_JUMP_S:
            # The autopilot's clock jumped (a reboot), or a message was held up for a second:
            # start again (a few bins rebuild the map either way).
            self._bins.clear()
        self._bins.append([local_t, local_t, off])
        while self._bins[0][0] < local_t - self.window_s:
            self._bins.popleft()
        self._fit = None

    def offset_at(self, local_t: float) -> float:
        if not self._bins:
            return math.inf
        if len(self._bins) < 3:
            return min(b[2] for b in self._bins)
        if self._fit is None:
            t = np.array([b[1] for b in self._bins])
            o = np.array([b[2] for b in self._bins])
            slope, intercept = np.polyfit(t - t[-1], o, 1)
            self._fit = (float(slope), float(intercept), float(t[-1]))
        slope, intercept, t_ref = self._fit
        return intercept + slope * (local_t - t_ref)

    def to_local(self, remote_t: float) -> float:
        """A remote time on this machine's clock (for times up to a frame or two ago)."""
        return remote_t + self.offset_at(time.monotonic())


def euler_from_quaternion(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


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
        self._home = None  # (lat, lon, alt AMSL) of home
        self._home_local = np.zeros(3)  # where home is in the autopilot's local frame
        self._truth: tuple[float, np.ndarray, float, float, float] | None = None  # (t, lat/lon/alt, r, p, y)
        self.clock = ClockMap()
        self.pose_source: str | None = None
        self._truth_ground_alt: float | None = None  # the simulator's ground (AMSL), where it says
        self._rx_error: BaseException | None = None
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
        truth_deadline = None
        while True:
            now = time.monotonic()
            estimate = self._pos is not None and self._att is not None
            if self._home is not None and self._truth is not None:
                self.pose_source = POSE_SOURCE_TRUTH
                break
            if self._home is not None and estimate:
                truth_deadline = truth_deadline or now + TRUTH_WAIT_S
                if now > truth_deadline:
                    self.pose_source = POSE_SOURCE_ESTIMATE
                    log.warning("camera '%s': no ground truth (HIL_STATE_QUATERNION, SIM_STATE) on '%s': rendering "
                                "from the autopilot's estimate, so the pad is drawn where the estimate puts it",
                                self.name, self.url)
                    break
            if self._rx_error is not None:
                raise FrameSourceError(f"camera '{self.name}': the MAVLink receiver failed: {self._rx_error}")
            if now > deadline:
                raise FrameSourceError(f"camera '{self.name}': no pose and home position from '{self.url}' "
                                       f"within {START_TIMEOUT_S:.0f} s")
            if now >= next_request:
                self._request_streams()
                next_request = now + 1.0
            time.sleep(0.05)
        if self.pose_source == POSE_SOURCE_TRUTH and self._truth_ground_alt is None:
            time.sleep(0.5)  # the parameter may be on its way
        self._ground = self.ground_ref()
        log.info("camera '%s': rendering from the %s", self.name, self.pose_source)
        pad = self.loaded.mission.pad
        pad_ned = self.pad_ned()
        obstacles = self.scenario.obstacles if self.scenario is not None else ()
        self._renderer = SceneRenderer(self.camera, self.pad, pad_ned[:2], math.radians(pad.heading_deg), obstacles=obstacles)
        self._world = ObstacleWorld(obstacles, pad_ned) if obstacles else None
        self._boot = time.monotonic()

    def ground_ref(self) -> tuple[float, float, float]:
        """The origin the scene is drawn in: home, on the ground. Home's altitude is the
        estimate's at arming; with the truth, the simulator's own ground where it says (SIH)."""
        lat, lon, alt = self._home
        if self.pose_source == POSE_SOURCE_TRUTH and self._truth_ground_alt is not None:
            alt = self._truth_ground_alt
        return lat, lon, alt

    def pad_ned(self) -> np.ndarray:
        """The pad in the frame the scene is drawn in (NED from ground_ref)."""
        ref = self.ground_ref()
        pad = self.loaded.mission.pad
        return geodetic_to_ned(pad.latitude_deg, pad.longitude_deg, ref[2], ref)

    def true_offset_from_pad(self) -> tuple[float, float] | None:
        """(horizontal m, height m) of the true vehicle from the pad, where the truth is known."""
        with self._lock:
            truth, home = self._truth, self._home
        if truth is None or home is None:
            return None
        pos = geodetic_to_ned(*truth[1], self.ground_ref()) - self.pad_ned()
        return float(np.hypot(pos[0], pos[1])), float(-pos[2])

    def _request_streams(self) -> None:
        m = self.conn.mav
        m.heartbeat_send(mavlink.MAV_TYPE_CAMERA, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
        for msg_id, hz in ((mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, POSE_RATE_HZ),
                           (mavlink.MAVLINK_MSG_ID_ATTITUDE, POSE_RATE_HZ),
                           (mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, POSE_RATE_HZ),
                           (mavlink.MAVLINK_MSG_ID_SIM_STATE, POSE_RATE_HZ)):
            m.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0)
        m.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)
        # PX4 SIH's ground altitude: home is where the estimate was at arming, decimetres off it.
        m.param_request_read_send(1, 1, SIH_GROUND_PARAM.encode(), -1)

    def _receive(self) -> None:
        try:
            self._receive_until_stopped()
        except Exception as exc:  # kept for _capture to report; a closed socket at the end is normal
            if not self._stop.is_set():
                log.error("camera '%s': MAVLink receiver failed: %s", self.name, exc)
                self._rx_error = exc

    def _receive_until_stopped(self) -> None:
        last_hb = 0.0
        wanted = ["LOCAL_POSITION_NED", "ATTITUDE", "HOME_POSITION", "PARAM_VALUE", *TRUTH_MESSAGES]
        while not self._stop.is_set():
            msg = self.conn.recv_match(type=wanted, blocking=True, timeout=0.1)
            now = time.monotonic()
            if now - last_hb > 1.0:
                self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_CAMERA, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                             mavlink.MAV_STATE_ACTIVE)
                last_hb = now
            if msg is None or msg.get_srcComponent() != 1:
                continue
            kind = msg.get_type()
            with self._lock:
                if kind == "PARAM_VALUE":
                    if msg.param_id == SIH_GROUND_PARAM:
                        self._truth_ground_alt = float(msg.param_value)
                    continue
                if kind == "HOME_POSITION":
                    self._home = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
                    self._home_local = np.array([msg.x, msg.y, msg.z])
                    continue
                if kind == "HIL_STATE_QUATERNION":
                    # PX4 SIH leaves time_usec at 0: such a pose is stamped on arrival.
                    t_ap = msg.time_usec * 1e-6 if msg.time_usec else None
                    if t_ap is not None:
                        self.clock.add(now, t_ap)
                    r, p, y = euler_from_quaternion(*msg.attitude_quaternion)
                    self._truth = (t_ap, (msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3), r, p, y)
                    self._truth_arrival = now
                    continue
                if kind == "SIM_STATE":
                    # ArduPilot's SIM_STATE carries no time: stamped on arrival.
                    lat = msg.lat_int * 1e-7 if getattr(msg, "lat_int", 0) else msg.lat
                    lon = msg.lon_int * 1e-7 if getattr(msg, "lon_int", 0) else msg.lon
                    self._truth = (None, (lat, lon, msg.alt), msg.roll, msg.pitch, msg.yaw)
                    self._truth_arrival = now
                    continue
                t_ap = msg.time_boot_ms * 1e-3
                self.clock.add(now, t_ap)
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
        if self._stop.is_set():
            return None
        if self._rx_error is not None or not self._rx_thread.is_alive():
            raise FrameSourceError(f"camera '{self.name}': the MAVLink receiver stopped: {self._rx_error}")
        with self._lock:
            if self.pose_source == POSE_SOURCE_TRUTH:
                t_ap, geo, roll, pitch, yaw = self._truth
                stamp = self.clock.to_local(t_ap) if t_ap is not None else self._truth_arrival
                ned = geodetic_to_ned(*geo, self._ground)
            else:
                pos, att = self._pos, self._att
                stamp = self.clock.to_local(max(pos[0], att[0]))  # the pose's time on this machine's clock
                # The local frame's origin is not home (HOME_POSITION's x/y/z says where home is).
                ned, roll, pitch, yaw = pos[1] - self._home_local, att[1], att[2], att[3]
        pose = camera_pose(ned, roll, pitch, yaw, self.mount.offset_frd_m, self.mount.yaw_deg)
        states = None
        if self._world is not None:
            self._world.step(stamp, -float(ned[2]), stamp - self._boot)
            states = self._world.state(stamp)
        img = self._renderer.render(pose, None, states)
        self._frames += 1
        noisy = img.astype(np.int16) + self._noise[self._frames % len(self._noise)]
        return np.clip(noisy, 0, 255).astype(np.uint8), stamp

    def _close(self) -> None:
        self._stop.set()
        if self._rx_thread is not None:
            self._rx_thread.join(timeout=1.0)  # before the socket goes: no read on a closed socket
        if self.conn is not None:
            self.conn.close()
