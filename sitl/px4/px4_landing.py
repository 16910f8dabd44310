"""One landing of `companion run` against PX4's SIH SITL, judged by PX4's own ground truth.

    python sitl/px4/px4_landing.py --px4 PX4_DIR --mission missions/demo.yaml [--pilot HOLD]

Starts PX4 (SIH quadrotor, lockstep) in a fresh folder, takes off to the mission's approach
height with a ground-station link of its own, then runs `companion run --now` with the camera
rendered from PX4's ground truth, and prints one JSON line: where the vehicle came down by the
truth, whether PX4 declared the landing and disarmed, and the companion's outcome. With
`--pilot MODE` a ground station switches PX4 to HOLD or POSCTL during the descent, and the line
says how late the companion's last setpoint came after the switch.

Ports (PX4's defaults, see its px4-rc.mavlink): companion 14540, ground station 14550, truth
19410 (SIH's own HIL_STATE_QUATERNION stream, read here). The startup file written next to the
airframe adds one MAVLink instance for the camera's truth (19420): PX4 answers only the first
client on each port.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
from companion.config import load_mission  # noqa: E402
from companion.geometry import geodetic_to_ned  # noqa: E402

mavlink = mavutil.mavlink
AIRFRAME = "10040_sihsim_quadx"
CAMERA_TRUTH_PORT = 19420
POST_FILE = f"""# companion (sitl/px4): the render camera's own link to SIH's ground truth.
mavlink start -x -u 19460 -r 400000 -m custom -o {CAMERA_TRUTH_PORT}
mavlink stream -r 50 -s HIL_STATE_QUATERNION -u 19460
"""
PX4_MODES = {"HOLD": (4, 3), "POSCTL": (3, 0), "LAND": (4, 6), "OFFBOARD": (6, 0)}


class Truth(threading.Thread):
    """SIH's HIL_STATE_QUATERNION (lat/lon/alt of the true vehicle), kept with arrival times."""

    def __init__(self, port: int = 19410):
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(f"udpin:0.0.0.0:{port}", source_system=255, source_component=191)
        self.samples: list[tuple[float, float, float, float, float]] = []  # (t, lat, lon, alt, vz)
        self.attitudes: list[tuple[float, float, float, float]] = []  # (t, roll, pitch, yaw), rad
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            msg = self.conn.recv_match(type="HIL_STATE_QUATERNION", blocking=True, timeout=0.2)
            if msg is not None:
                now = time.monotonic()
                self.samples.append((now, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3, msg.vz * 1e-2))
                w, x, y, z = msg.attitude_quaternion
                self.attitudes.append((now, math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
                                       math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))),
                                       math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))))


class GroundStation:
    def __init__(self, port: int = 14550):
        self.conn = mavutil.mavlink_connection(f"udpin:0.0.0.0:{port}", source_system=255, source_component=190)
        self.mode: tuple[int, int] | None = None
        self.armed = False
        self.landed_state = 0
        self.alt_rel = 0.0
        self.home_alt = math.nan
        self.texts: list[str] = []
        self.estimates: list[tuple[float, float, float, float]] = []  # (t, lat, lon, alt) from GLOBAL_POSITION_INT
        self.disarmed_t: float | None = None
        self.landed_t: float | None = None
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._rx, daemon=True)

    def _rx(self) -> None:
        next_manual = 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            if now >= next_manual:  # a centred virtual stick, so that POSCTL has manual input
                self.conn.mav.manual_control_send(1, 0, 0, 500, 0, 0)
                self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                next_manual = now + 0.1
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is None or msg.get_srcSystem() != 1 or msg.get_srcComponent() != 1:
                continue
            kind = msg.get_type()
            if kind == "HEARTBEAT":
                armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                if self.armed and not armed:
                    self.disarmed_t = now
                self.armed = armed
                self.mode = ((msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF)
            elif kind == "EXTENDED_SYS_STATE":
                if msg.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND and self.landed_state != msg.landed_state \
                    and self.armed:
                    self.landed_t = now
                self.landed_state = msg.landed_state
            elif kind == "GLOBAL_POSITION_INT":
                self.alt_rel = msg.relative_alt * 1e-3
                self.estimates.append((now, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3))
            elif kind == "HOME_POSITION":
                self.home_alt = msg.altitude * 1e-3
            elif kind == "STATUSTEXT":
                self.texts.append(msg.text)

    def command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, cmd, 0, *p)

    def set_mode(self, name: str) -> None:
        main, sub = PX4_MODES[name]
        self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    def set_param(self, name: str, value: float, integer: bool = False) -> None:
        kind = mavlink.MAV_PARAM_TYPE_INT32 if integer else mavlink.MAV_PARAM_TYPE_REAL32
        if integer:  # PX4 reads an INT32 parameter's bytes from the float field
            import struct
            value = struct.unpack("f", struct.pack("i", int(value)))[0]
        self.conn.mav.param_set_send(1, 1, name.encode(), value, kind)


class SetpointTap(threading.Thread):
    """A UDP relay between the companion and PX4's offboard port that notes when each setpoint
    the companion sends passes (the companion's own record cannot show what reached the wire)."""

    def __init__(self, listen_port: int = 14540, px4_port: int = 14580, companion_port: int = 24540):
        super().__init__(daemon=True)
        import socket
        self.px4_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.px4_side.bind(("127.0.0.1", listen_port))  # PX4 sends here
        self.companion_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.companion_side.bind(("127.0.0.1", companion_port))  # the companion's udpout goes here
        self.px4_addr = ("127.0.0.1", px4_port)
        self.companion_addr = None
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.px4_parser = mavlink.MAVLink(None)
        self.px4_parser.robust_parsing = True
        self.setpoint_times: list[float] = []
        # What the companion was told of PX4's local position: (arrival t, time_boot s, x, y, z, vx, vy, vz).
        self.local: list[tuple[float, ...]] = []
        self.attitude: list[tuple[float, ...]] = []  # (arrival t, time_boot s, roll, pitch, yaw), rad
        self.stop = threading.Event()

    def run(self) -> None:
        import select
        while not self.stop.is_set():
            ready, _, _ = select.select([self.px4_side, self.companion_side], [], [], 0.1)
            for sock in ready:
                data, addr = sock.recvfrom(65535)
                if sock is self.px4_side:
                    if self.companion_addr is not None:
                        self.companion_side.sendto(data, self.companion_addr)
                    for msg in self.px4_parser.parse_buffer(data) or []:
                        if msg.get_type() == "LOCAL_POSITION_NED":
                            self.local.append((time.monotonic(), msg.time_boot_ms * 1e-3, msg.x, msg.y, msg.z,
                                               msg.vx, msg.vy, msg.vz))
                        elif msg.get_type() == "ATTITUDE":
                            self.attitude.append((time.monotonic(), msg.time_boot_ms * 1e-3, msg.roll, msg.pitch, msg.yaw))
                    continue
                self.companion_addr = addr
                self.px4_side.sendto(data, self.px4_addr)
                for msg in self.parser.parse_buffer(data) or []:
                    if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                        self.setpoint_times.append(time.monotonic())


def estimate_error(truth, estimates, t0: float) -> dict:
    """PX4's position estimate against SIH's truth during the landing: median and max, horizontal
    and vertical (each estimate against the truth sample nearest in arrival time)."""
    import numpy as np

    if not truth or not estimates:
        return {}
    tt = np.array([s[0] for s in truth])
    ref = truth[0][1:4]
    h, v = [], []
    for t, lat, lon, alt in estimates:
        if t < t0:
            continue
        i = int(np.clip(np.searchsorted(tt, t), 0, len(tt) - 1))
        d = geodetic_to_ned(lat, lon, alt, ref) - geodetic_to_ned(*truth[i][1:4], ref)
        h.append(math.hypot(d[0], d[1]))
        v.append(abs(d[2]))
    if not h:
        return {}
    return {"horizontal_median_m": round(float(np.median(h)), 3), "horizontal_max_m": round(float(np.max(h)), 3),
            "vertical_median_m": round(float(np.median(v)), 3), "vertical_max_m": round(float(np.max(v)), 3)}


class NotInTime(Exception):
    pass


def np_save_estimates(path: Path, truth: Truth, estimates, tap: SetpointTap) -> None:
    """The series, for fitting the fake autopilot's estimator-error model: SIH's truth (position
    and attitude), PX4's global estimate (ground station) and the local position, velocity and
    attitude the companion was sent."""
    path.write_text(json.dumps({"truth": truth.samples, "truth_attitude": truth.attitudes, "estimates": estimates,
                                "local": tap.local, "attitude": tap.attitude}))


def wait(cond, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise NotInTime(f"{what} not within {timeout_s:.0f} s")
        time.sleep(0.1)


def start_px4(px4_dir: Path, workdir: Path, log) -> subprocess.Popen:
    build = px4_dir / "build" / "px4_sitl_sih"
    post = build / "etc" / "init.d-posix" / "airframes" / f"{AIRFRAME}.post"
    post.write_text(POST_FILE)
    env = dict(os.environ, PX4_SIM_MODEL="sihsim_quadx", PX4_SIMULATOR="sihsim", PX4_SYS_AUTOSTART=AIRFRAME.split("_")[0])
    return subprocess.Popen([str(build / "bin" / "px4"), "-d", str(build / "etc"), "-s", "etc/init.d-posix/rcS"],
                            cwd=workdir, env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--px4", required=True, type=Path, help="PX4-Autopilot folder built by sitl/px4/build.sh")
    ap.add_argument("--mission", default="missions/demo.yaml")
    ap.add_argument("--pilot", choices=["HOLD", "POSCTL"], help="a ground station takes over at --pilot-height-m")
    ap.add_argument("--pilot-height-m", type=float, default=6.0)
    ap.add_argument("--out", type=Path, default=None, help="folder for PX4's and the companion's logs")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="a PX4 parameter to set before take-off (an integer VALUE sets an INT32), e.g. EKF2_RNG_CTRL=0")
    ap.add_argument("--timeout-s", type=float, default=240.0)
    args = ap.parse_args()

    loaded = load_mission(args.mission)
    pad = loaded.mission.pad
    out = args.out or Path(tempfile.mkdtemp(prefix="px4-landing-"))
    out.mkdir(parents=True, exist_ok=True)
    workdir = out / "px4"
    workdir.mkdir(exist_ok=True)
    px4_log = open(out / "px4.log", "w")
    px4 = start_px4(args.px4.resolve(), workdir, px4_log)
    truth = Truth()
    truth.start()
    gcs = GroundStation()
    gcs.thread.start()
    tap = SetpointTap()
    tap.start()
    result: dict = {"mission": args.mission, "pilot": args.pilot, "control": loaded.mission.control}
    companion = None
    try:
        wait(lambda: gcs.mode is not None, 60, "PX4 heartbeat")
        wait(lambda: bool(truth.samples), 30, "SIH ground truth")
        ground_alt = truth.samples[-1][3]  # standing on the ground, before take-off
        gcs.set_param("MIS_TAKEOFF_ALT", float(loaded.mission.approach.altitude_m))
        for item in args.param:
            name, _, value = item.partition("=")
            gcs.set_param(name, float(value), integer="." not in value)
        result["params"] = args.param
        # Arm once the estimator is ready (PX4 refuses before), then take off.
        deadline = time.monotonic() + 90
        while not gcs.armed:
            if time.monotonic() > deadline:
                raise NotInTime("PX4 would not arm within 90 s")
            gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            time.sleep(1.0)
            if gcs.armed:
                break
        gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
        wait(lambda: gcs.alt_rel > loaded.mission.approach.altitude_m - 1.0, 90, "take-off")
        time.sleep(3.0)
        if loaded.mission.control == "landing_target":
            # The autopilot's precision landing starts above the pad: fly there first (PX4's
            # reposition, as a ground station's "go to").
            gcs.conn.mav.command_int_send(1, 1, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_DO_REPOSITION, 0, 0,
                                          -1, 1, 0, math.nan, int(pad.latitude_deg * 1e7), int(pad.longitude_deg * 1e7),
                                          float(ground_alt + loaded.mission.approach.altitude_m))
            time.sleep(12.0)
        cmd = [sys.executable, "-m", "companion", "run", "--mission", args.mission, "--connect", f"udpout://127.0.0.1:{tap.companion_side.getsockname()[1]}",
               "--camera", "render:mavlink", "--render-url", f"udpin:0.0.0.0:{CAMERA_TRUTH_PORT}", "--now",
               "--record-dir", str(out / "runs")]
        env = dict(os.environ)
        t_start = time.monotonic()
        gcs.landed_t = None  # (it stood on the ground before the take-off)
        companion = subprocess.Popen(cmd, cwd=REPO, stdout=open(out / "companion.log", "w"), stderr=subprocess.STDOUT,
                                     env=env)
        switched_t = None
        while companion.poll() is None:
            if time.monotonic() - t_start > args.timeout_s:
                companion.send_signal(signal.SIGINT)
                companion.wait(20)
                break
            if args.pilot and switched_t is None and gcs.mode == PX4_MODES["OFFBOARD"] \
                    and gcs.alt_rel < args.pilot_height_m:
                gcs.set_mode(args.pilot)
                switched_t = time.monotonic()
                result["pilot_switch_height_m"] = round(gcs.alt_rel, 2)
            time.sleep(0.05)
        result["companion_exit"] = companion.returncode
        result["seconds"] = round(time.monotonic() - t_start, 1)
        if not args.pilot:
            try:
                wait(lambda: not gcs.armed, 20, "disarm after the landing")
            except NotInTime as exc:
                result["error"] = str(exc)
        # PX4's EXTENDED_SYS_STATE may say "on ground" only after the disarm's heartbeat: its
        # "Landing detected" text counts too.
        result["px4_landed"] = gcs.landed_t is not None or any("Landing detected" in t for t in gcs.texts)
        result["px4_disarmed"] = not gcs.armed
        # Where it came down, by SIH's truth: the last truth sample (on the ground).
        if truth.samples:
            _, lat, lon, alt, _ = truth.samples[-1]
            ned = geodetic_to_ned(lat, lon, ground_alt, (pad.latitude_deg, pad.longitude_deg, ground_alt))
            result["true_error_m"] = round(float(math.hypot(ned[0], ned[1])), 4)
            result["true_height_m"] = round(alt - ground_alt, 2)
            # SIH's ground stops a vehicle only while its net force points down: one that arrives
            # braking sinks through it (0.5 m seen) and moves on below it. Where the legs would
            # have stopped it: the first truth sample at the ground.
            first = next((x for x in truth.samples if x[0] > t_start and x[3] - ground_alt <= 0.02), None)
            if first is not None:
                ned = geodetic_to_ned(first[1], first[2], ground_alt, (pad.latitude_deg, pad.longitude_deg, ground_alt))
                result["true_error_at_ground_m"] = round(float(math.hypot(ned[0], ned[1])), 4)
        result["estimate_error"] = estimate_error(truth.samples, gcs.estimates, t_start)
        np_save_estimates(out / "estimate_vs_truth.json", truth, gcs.estimates, tap)
        log_text = (out / "companion.log").read_text(errors="replace")
        result["traceback"] = "Traceback" in log_text
        result["outcome"] = next((ln for ln in log_text.splitlines()[::-1] if ln.startswith("outcome:")), None)
        if switched_t is not None:
            late = [t - switched_t for t in tap.setpoint_times if t > switched_t]
            result["setpoints_after_switch"] = len(late)
            result["last_setpoint_after_switch_s"] = round(max(late), 3) if late else None
            result["mode_after"] = [k for k, v in PX4_MODES.items() if v == gcs.mode]
        result["px4_texts"] = [t for t in gcs.texts if "land" in t.lower() or "fail" in t.lower()][-6:]
        result["out"] = str(out)
    finally:
        if companion is not None and companion.poll() is None:
            companion.kill()
        truth.stop.set()
        tap.stop.set()
        gcs.stop.set()
        os.killpg(px4.pid, signal.SIGTERM)
        try:
            px4.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(px4.pid, signal.SIGKILL)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
