"""A PX4-like fake autopilot speaking MAVLink 2 over UDP (pymavlink).

Enough of PX4 for the companion's unchanged MAVSDK calls: heartbeat with PX4 custom modes,
arming, DO_SET_MODE / NAV_LAND / NAV_RETURN_TO_LAUNCH with COMMAND_ACK, velocity setpoints
(SET_POSITION_TARGET_LOCAL_NED, NED and body frames, yaw or yaw rate), the telemetry MAVSDK
reads, SET_MESSAGE_INTERVAL, the offboard-loss failsafe (COM_OF_LOSS_T), landing detection
and auto-disarm (COM_DISARM_LAND). It steps the physics in real time, knows the truth and
records everything a test needs to judge the companion from the outside.
"""

from __future__ import annotations

import math
import os
import socket
import struct
import time
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from companion.geometry import ned_to_geodetic, rot_ned_from_body  # noqa: E402

from .obstacles import IntruderWorld, ObstacleWorld  # noqa: E402
from .physics import GpsErrorModel, Multicopter, VehicleTruth, WindModel  # noqa: E402
from .scenario import Scenario  # noqa: E402

mavlink = mavutil.mavlink

PHYSICS_DT_S = 0.005
TRAJECTORY_PERIOD_S = 0.04
OFFBOARD_ENTRY_SETPOINT_AGE_S = 0.5  # PX4 wants a live setpoint stream before OFFBOARD
LANDED_CONFIRM_S = 0.3
# PX4's vertical velocity loop (MPC_Z_VEL_I_ACC) and how far below hover the thrust must fall
# for "low thrust" (MulticopterLandDetector: 60 % of the way from MPC_THR_MIN 0.08 to a hover
# thrust of 0.5 with the hover-thrust estimate valid, in m/s^2 of upward acceleration).
PX4_Z_VEL_I_ACC_PER_S = 2.0
PX4_LOW_THRUST_DEFICIT_M_S2 = 3.3
GROUND_VERTICAL_VELOCITY_ERROR_SCALE = 0.35  # PX4 SIH standing: 0.07 m/s rms vertical velocity error, 0.19 flying
HOLD_POSITION_GAIN_PER_S = 1.0
HOLD_MAX_SPEED_M_S = 3.0
RTL_SPEED_M_S = 5.0
# Precision landing on LANDING_TARGET (PX4 precland / ArduPilot PLND, simplified): steer over the
# target, descend while within the acceptance radius (PX4 PLD_HACC_RAD), hold while the target is
# lost, and land plainly once it has been lost for PLD_BTOUT.
PRECLAND_GAIN_PER_S = 1.2
PRECLAND_MAX_SPEED_M_S = 1.5
PRECLAND_ACCEPT_RADIUS_M = 0.2
PRECLAND_TARGET_TIMEOUT_S = 1.0
PRECLAND_LOST_LAND_AFTER_S = 5.0
ARM_FORCE_MAGIC = 21196
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux value; Python 3.11 lacks the name
# A loop iteration this much later than its 5 ms period is logged: the host did not run us.
LOOP_STALL_S = 0.012

# PX4 custom modes: (main_mode, sub_mode)
PX4_MODES = {
    "MANUAL": (1, 0), "ALTCTL": (2, 0), "POSCTL": (3, 0),
    "READY": (4, 1), "TAKEOFF": (4, 2), "HOLD": (4, 3), "MISSION": (4, 4), "RTL": (4, 5), "LAND": (4, 6),
    "PRECLAND": (4, 9),
    "ACRO": (5, 0), "OFFBOARD": (6, 0), "STABILIZED": (7, 0),
}
MODE_BY_CUSTOM = {v: k for k, v in PX4_MODES.items()}
PILOT_MODES = {"MANUAL", "ALTCTL", "POSCTL", "ACRO", "STABILIZED"}

# Telemetry streams: message name -> default rate (Hz), as PX4 sends on an onboard link.
DEFAULT_STREAM_HZ = {
    "HEARTBEAT": 1.0, "GLOBAL_POSITION_INT": 30.0, "LOCAL_POSITION_NED": 30.0, "ATTITUDE": 50.0,
    "EXTENDED_SYS_STATE": 5.0, "HOME_POSITION": 0.5, "SYS_STATUS": 2.0, "BATTERY_STATUS": 1.0,
    "GPS_RAW_INT": 5.0, "DISTANCE_SENSOR": 20.0, "CURRENT_MODE": 0.5,
    # The simulator's ground truth, as PX4 SIH publishes it (on request here; on a link of its own there).
    "HIL_STATE_QUATERNION": 0.0,
}
MSG_ID = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in DEFAULT_STREAM_HZ}
NAME_BY_ID = {v: k for k, v in MSG_ID.items()}

SENSORS_PRESENT = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_LASER_POSITION
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)


@dataclass
class Setpoint:
    t: float
    frame: int
    type_mask: int
    vel: np.ndarray
    yaw: float | None
    yaw_rate: float | None


class FakeAutopilot:
    def __init__(self, scenario: Scenario, pad_ned, pad_heading_rad: float, start_ned, start_yaw_rad: float,
                 bind: str = "127.0.0.1:0", truth_out=None):
        self.sc = scenario
        rng = np.random.default_rng(scenario.seed)
        self.rng = rng
        self.home_ref = (scenario.home.latitude_deg, scenario.home.longitude_deg, scenario.home.altitude_amsl_m)
        self.pad_ned0 = np.array([pad_ned[0], pad_ned[1], 0.0])
        self.pad_velocity = np.array([scenario.pad.velocity_north_m_s, scenario.pad.velocity_east_m_s, 0.0])
        self.pad_heading = pad_heading_rad
        truth = VehicleTruth(pos=np.array(start_ned, float), yaw=start_yaw_rad, on_ground=start_ned[2] >= 0)
        self.vehicle = Multicopter(scenario.airframe, truth)
        self.wind = WindModel(scenario.wind, rng)
        self.gps = GpsErrorModel(scenario.gps, rng)
        self.wind_now = self.wind.step(0.0)
        self.gps_err = self.gps.step(0.0)
        self.fault_started: dict[int, float] = {}  # scripted vehicle faults, by index: when each began
        self.position_offset = np.zeros(3)  # what a GPS glitch or an EKF reset adds to the estimate
        self.truth_out = truth_out
        self.obstacles = ObstacleWorld(scenario.obstacles, self.pad_ned0)
        self.intruders = IntruderWorld(scenario.intruders, self.pad_ned0)
        self.precland_target: tuple[float, np.ndarray] | None = None
        self.precland_lost_since: float | None = None
        self.link_drop_started: dict[int, float] = {}
        self.conn = mavutil.mavlink_connection(f"udpin:{bind}", source_system=1, source_component=1)
        self.port = self.conn.port.getsockname()[1]
        self._install_rx_timestamps()
        self.rx_time = time.monotonic()
        self.boot = time.monotonic()
        self.armed = not truth.on_ground
        self.mode = "HOLD" if self.armed else "READY"
        self.hold_target = self._pos_est().copy()
        self.setpoint: Setpoint | None = None
        self.stream_hz = dict(DEFAULT_STREAM_HZ)
        self.stream_hz["HEARTBEAT"] = scenario.autopilot.heartbeat_rate_hz
        self.next_send = {name: 0.0 for name in self.stream_hz}
        self.on_ground_since: float | None = time.monotonic() if truth.on_ground else None
        self.landed = truth.on_ground
        self.landed_since = time.monotonic()
        self.current_mode_sent: str | None = None
        self.contact_since: float | None = None
        self.ground_push_m = 0.0
        self.fired_pilot_actions: set[int] = set()
        # PX4's vehicle_status.failsafe: set by its own failsafe, cleared by any other mode change or
        # a disarm. It shows in every HEARTBEAT (MAV_STATE_CRITICAL), so a link that was down when
        # the failsafe's STATUSTEXT went out still learns of it; a pilot's mode carries no such flag.
        self.failsafe = False
        self.link_dropped_now = False
        self.last_traj = 0.0
        self.record = {
            "scenario": scenario.name, "pad_ned": self.pad_ned0[:2].tolist(), "pad_velocity": self.pad_velocity[:2].tolist(), "pad_heading_rad": pad_heading_rad,
            "setpoints": [], "modes": [], "commands": [], "trajectory": [], "statustext": [],
            "events": [], "obstacles": [], "landing_targets": [], "routed": [], "obstacle_sizes": [list(o.size) for o in scenario.obstacles],
            "obstacle_labels": [o.detector_label for o in scenario.obstacles], "intruders": [], "touchdown": None, "companion_heartbeats": 0, "loop_stalls": [], "disarmed_t": None,
        }
        self._log_mode(self.mode, "start")

    # ------------------------------------------------------------------ helpers

    def _install_rx_timestamps(self) -> None:
        """Stamp each datagram with the kernel's arrival time (SO_TIMESTAMPNS).

        The log then shows when setpoints reached this machine, not when this process got
        round to reading them, so a busy simulator does not masquerade as a late companion.
        """
        sock = self.conn.port
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        conn = self.conn
        ancillary = socket.CMSG_SPACE(struct.calcsize("ll"))

        def recv(n=None):
            try:
                data, anc, _flags, addr = sock.recvmsg(65535, ancillary)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                return ""
            stamp = None
            for level, kind, payload in anc:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                    sec, nsec = struct.unpack("ll", payload[: struct.calcsize("ll")])
                    stamp = sec + nsec * 1e-9
            # wall clock -> monotonic, at the moment of reading
            self.rx_time = time.monotonic() - (time.time() - stamp) if stamp is not None else time.monotonic()
            conn.clients.add(addr)
            conn.clients_last_alive[addr] = time.time()
            return data

        conn.recv = recv

    def pad_position(self, t: float) -> np.ndarray:
        return self.pad_ned0 + self.pad_velocity * (t - self.boot)

    def _now(self) -> float:
        return time.monotonic()

    def clock_s(self, now: float | None = None) -> float:
        """The autopilot's own clock (time since boot): its rate and offset against the wall
        clock are the scenario's, as PX4's lockstep SITL clock runs slow on a loaded machine."""
        ap = self.sc.autopilot
        return ap.clock_offset_s + ap.clock_rate * ((self._now() if now is None else now) - self.boot)

    def _boot_ms(self) -> int:
        return int(self.clock_s() * 1000) & 0xFFFFFFFF

    def _pos_est(self) -> np.ndarray:
        return self.vehicle.s.pos + self.gps_err + self.position_offset

    def _fault_on(self, kind: str, now: float) -> bool:
        return any(f.kind == kind and i in self.fault_started and now - self.fault_started[i] < f.duration_s
                   for i, f in enumerate(self.sc.vehicle_faults))

    def _vehicle_faults(self, now: float) -> None:
        """Start the scripted vehicle faults whose time has come; keep the position offset."""
        height = -self.vehicle.s.pos[2]
        offset = np.zeros(3)
        for i, f in enumerate(self.sc.vehicle_faults):
            if i not in self.fault_started and self.armed and (f.below_height_m is None or height < f.below_height_m) \
                    and (f.after_s is None or now - self.boot >= f.after_s):
                self.fault_started[i] = now
                self._event(f"fault: {f.kind}")
                if f.kind == "battery_failsafe":
                    self._status_text(mavlink.MAV_SEVERITY_CRITICAL, f"Low battery: {f.action.lower()}")
                    self.set_mode(f.action, "failsafe")
            start = self.fault_started.get(i)
            if start is None:
                continue
            jump = np.array([f.jump_north_m, f.jump_east_m, 0.0])
            if f.kind == "ekf_reset" or (f.kind == "gps_glitch" and now - start < f.duration_s):
                offset += jump
        self.position_offset = offset

    def _vel_est(self) -> np.ndarray:
        # What the autopilot's velocity loop holds: with an estimator that wanders, "still" is
        # moving in truth (PX4 SIH drifted 0.2-0.5 m in its last metre with zero commanded).
        error = self.gps.velocity_error.copy()
        if self.vehicle.s.on_ground:
            # Standing, PX4's vertical velocity settles (SIH: 0.07 m/s rms against 0.19 in the
            # air); the horizontal one does not (0.2-0.3 m/s).
            error[2] *= GROUND_VERTICAL_VELOCITY_ERROR_SCALE
        return self.vehicle.s.vel + error

    def _tilt_est(self) -> tuple[float, float]:
        """The estimate's roll and pitch (HIL_STATE_QUATERNION has the truth)."""
        tilt = self.gps.tilt_error
        return self.vehicle.s.roll + float(tilt[0]), self.vehicle.s.pitch + float(tilt[1])

    def _event(self, text: str) -> None:
        self.record["events"].append((self._now(), text))

    def _log_mode(self, mode: str, cause: str) -> None:
        self.record["modes"].append((self._now(), mode, cause))

    def set_mode(self, mode: str, cause: str) -> None:
        if mode == self.mode:
            return
        self.mode = mode
        self.failsafe = cause == "failsafe"
        self._log_mode(mode, cause)
        if mode in ("HOLD", "LAND", "PRECLAND") or mode in PILOT_MODES:
            self.hold_target = self._pos_est().copy()
        if mode == "RTL":
            self.rtl_stage = "climb"

    # ------------------------------------------------------------------ receive

    def _ack(self, msg, command: int, result: int) -> None:
        self.conn.mav.command_ack_send(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def _handle(self, msg) -> None:
        kind = msg.get_type()
        now = self._now()
        target = getattr(msg, "target_component", None)
        if target not in (None, 0, 1) or getattr(msg, "target_system", 1) not in (0, 1):
            # For another component or system (a ground station's command to the companion, its
            # ACK back): route it on, as an autopilot routes MAVLink between its links.
            self.conn.write(msg.get_msgbuf())
            self.record["routed"].append((now, kind, msg.get_srcSystem(), msg.get_srcComponent(), target))
            return
        if kind == "HEARTBEAT":
            if msg.get_srcSystem() != 1 or msg.get_srcComponent() != 1:
                self.record["companion_heartbeats"] += 1
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._on_setpoint(msg, self.rx_time)
        elif kind == "COMMAND_LONG":
            result = self._on_command(msg)
            self.record["commands"].append((now, msg.command, [msg.param1, msg.param2, msg.param3], result))
            self._ack(msg, msg.command, result)
        elif kind == "COMMAND_INT":
            self.record["commands"].append((now, msg.command, [msg.param1, msg.param2, msg.param3], 3))
            self._ack(msg, msg.command, mavlink.MAV_RESULT_UNSUPPORTED)
        elif kind == "SET_MODE":
            main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
            if (main, sub) in MODE_BY_CUSTOM:
                self._request_mode(MODE_BY_CUSTOM[(main, sub)])
        elif kind == "STATUSTEXT":
            self.record["statustext"].append((now, msg.severity, msg.text))
        elif kind == "LANDING_TARGET":
            self._on_landing_target(msg, self.rx_time)

    def _on_setpoint(self, msg, now: float) -> None:
        if msg.target_system not in (0, 1):
            return
        mask = msg.type_mask
        vel = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        yaw = None if mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE else float(msg.yaw)
        yaw_rate = None if mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE else float(msg.yaw_rate)
        velocity_only = (mask & 0b111) == 0b111 and not (mask & 0b111000)
        if not velocity_only:
            self._event(f"unsupported setpoint type_mask 0x{mask:X}: treated as hover")
            vel = np.zeros(3)
        self.setpoint = Setpoint(now, msg.coordinate_frame, mask, vel, yaw, yaw_rate)
        self.record["setpoints"].append(
            (now, msg.coordinate_frame, mask, float(vel[0]), float(vel[1]), float(vel[2]),
             yaw if yaw is not None else float("nan"), yaw_rate if yaw_rate is not None else float("nan"), self.mode)
        )

    def _on_landing_target(self, msg, now: float) -> None:
        """Where the target is, in the local frame, by each autopilot's reading of the message."""
        self.record["landing_targets"].append(
            (now, msg.frame, msg.position_valid, msg.x, msg.y, msg.z, msg.distance, msg.angle_x, msg.angle_y,
             list(msg.q), msg.type, msg.time_usec, msg.get_srcComponent()))
        pos, s = self._pos_est(), self.vehicle.s
        target = None
        if msg.frame == mavlink.MAV_FRAME_LOCAL_NED and msg.position_valid:
            target = np.array([msg.x, msg.y, msg.z])  # PX4: absolute, in the local frame
        elif msg.frame in (mavlink.MAV_FRAME_BODY_FRD, mavlink.MAV_FRAME_LOCAL_FRD):
            # ArduPilot: a line of sight from the vehicle, body-fixed (BODY_FRD) or heading-aligned (LOCAL_FRD).
            if msg.position_valid and msg.distance > 0:
                los = np.array([msg.x, msg.y, msg.z]) / msg.distance
            else:
                los = np.array([-math.tan(msg.angle_y), math.tan(msg.angle_x), 1.0])
                los /= np.linalg.norm(los)
            # PX4 turns a body-frame target with its own attitude estimate.
            roll, pitch = self._tilt_est() if msg.frame == mavlink.MAV_FRAME_BODY_FRD else (0.0, 0.0)
            ned = rot_ned_from_body(roll, pitch, s.yaw) @ los
            if ned[2] > 0.05:
                # ArduPilot scales the line of sight to the ground by its own height estimate.
                target = pos + ned * (-pos[2] / ned[2])
        if target is not None:
            self.precland_target = (now, target)

    def _request_mode(self, mode: str) -> int:
        if mode == "OFFBOARD":
            sp = self.setpoint
            if sp is None or self._now() - sp.t > OFFBOARD_ENTRY_SETPOINT_AGE_S:
                self._event("OFFBOARD rejected: no setpoint stream")
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            if not self.armed:
                return mavlink.MAV_RESULT_DENIED
        if mode in ("LAND", "RTL", "PRECLAND") and not self.armed:
            return mavlink.MAV_RESULT_DENIED
        self.set_mode(mode, "command")
        return mavlink.MAV_RESULT_ACCEPTED

    def _on_command(self, msg) -> int:
        cmd = msg.command
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 >= 0.5:
                if self.armed:
                    return mavlink.MAV_RESULT_ACCEPTED
                if not self.vehicle.s.on_ground:
                    return mavlink.MAV_RESULT_DENIED
                self.armed = True
                self._event("armed")
                return mavlink.MAV_RESULT_ACCEPTED
            if not self.armed:
                return mavlink.MAV_RESULT_ACCEPTED
            forced = math.isfinite(msg.param2) and int(msg.param2) == ARM_FORCE_MAGIC  # MAVSDK sends NaN
            if not self.landed and not forced:
                return mavlink.MAV_RESULT_DENIED
            self._disarm("disarm command")
            return mavlink.MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            main, sub = int(msg.param2), int(msg.param3)
            mode = MODE_BY_CUSTOM.get((main, sub)) or MODE_BY_CUSTOM.get((main, 0))
            if mode is None:
                return mavlink.MAV_RESULT_UNSUPPORTED
            return self._request_mode(mode)
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            return self._request_mode("LAND")
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._request_mode("RTL")
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = NAME_BY_ID.get(int(msg.param1))
            if name is None:
                return mavlink.MAV_RESULT_UNSUPPORTED
            if name == "HEARTBEAT" and not self.sc.autopilot.heartbeat_rate_settable:
                return mavlink.MAV_RESULT_FAILED  # PX4: HEARTBEAT is a constant-rate stream
            interval_us = msg.param2
            if interval_us == 0:
                self.stream_hz[name] = DEFAULT_STREAM_HZ[name]
            elif interval_us < 0:
                self.stream_hz[name] = 0.0
            else:
                self.stream_hz[name] = 1e6 / interval_us
            self.next_send[name] = 0.0
            return mavlink.MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            wanted = int(msg.param1)
            if wanted == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                self._send_autopilot_version()
                return mavlink.MAV_RESULT_ACCEPTED
            if wanted in NAME_BY_ID:
                self.next_send[NAME_BY_ID[wanted]] = 0.0
                return mavlink.MAV_RESULT_ACCEPTED
            return mavlink.MAV_RESULT_UNSUPPORTED
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _disarm(self, why: str) -> None:
        self.armed = False
        self.failsafe = False
        self.record["disarmed_t"] = self._now()
        self._event(f"disarmed ({why})")

    # ------------------------------------------------------------------ control per mode

    def _mode_setpoint(self, now: float):
        """Velocity setpoint (NED) and yaw / yaw-rate setpoints for the current mode."""
        s = self.vehicle.s
        pos = self._pos_est()
        if self.mode == "OFFBOARD":
            sp = self.setpoint
            if sp is None or now - sp.t > self.sc.autopilot.offboard_loss_timeout_s:
                action = "LAND" if self.sc.autopilot.offboard_loss_action == "land" else "HOLD"
                self._event(f"offboard setpoints lost for > {self.sc.autopilot.offboard_loss_timeout_s} s: failsafe {action}")
                self.set_mode(action, "failsafe")
                self._status_text(mavlink.MAV_SEVERITY_CRITICAL, f"Failsafe activated: no offboard signal, {action.title()}")
                return self._mode_setpoint(now)
            vel = sp.vel
            if sp.frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED, mavlink.MAV_FRAME_BODY_FRD):
                c, si = math.cos(s.yaw), math.sin(s.yaw)
                vel = np.array([c * vel[0] - si * vel[1], si * vel[0] + c * vel[1], vel[2]])
            if sp.yaw is not None:
                return vel, sp.yaw, None
            if sp.yaw_rate is not None:
                return vel, None, sp.yaw_rate
            return vel, s.yaw, None
        if self.mode == "RTL":
            return self._rtl_setpoint(pos)
        if self.mode == "PRECLAND" or (self.mode == "LAND" and self._target_fresh(now)):
            return self._precland_setpoint(now, pos)
        target = self.hold_target
        vel = np.clip(HOLD_POSITION_GAIN_PER_S * (target - pos), -HOLD_MAX_SPEED_M_S, HOLD_MAX_SPEED_M_S)
        if self.mode == "LAND":
            vel[2] = self.sc.autopilot.land_speed_m_s
        return vel, None, 0.0

    def _target_fresh(self, now: float) -> bool:
        return self.precland_target is not None and now - self.precland_target[0] < PRECLAND_TARGET_TIMEOUT_S

    def _precland_setpoint(self, now: float, pos):
        vel = np.zeros(3)
        if self._target_fresh(now):
            self.precland_lost_since = None
            err = self.precland_target[1][:2] - pos[:2]
            self.hold_target = np.array([*self.precland_target[1][:2], pos[2]])
            vel[:2] = np.clip(PRECLAND_GAIN_PER_S * err, -PRECLAND_MAX_SPEED_M_S, PRECLAND_MAX_SPEED_M_S)
            if np.linalg.norm(err) < PRECLAND_ACCEPT_RADIUS_M + 0.03 * max(-pos[2], 0.0):
                vel[2] = self.sc.autopilot.land_speed_m_s
            return vel, None, 0.0
        self.precland_lost_since = self.precland_lost_since or now
        vel[:2] = np.clip(HOLD_POSITION_GAIN_PER_S * (self.hold_target[:2] - pos[:2]), -HOLD_MAX_SPEED_M_S, HOLD_MAX_SPEED_M_S)
        if now - self.precland_lost_since > PRECLAND_LOST_LAND_AFTER_S:
            vel[2] = self.sc.autopilot.land_speed_m_s  # PX4 PLD_BTOUT: give up and land where it is
        return vel, None, 0.0

    def _rtl_setpoint(self, pos):
        alt = self.sc.autopilot.rtl_altitude_m
        home = np.zeros(3)
        vel = np.zeros(3)
        if self.rtl_stage == "climb":
            vel[2] = -2.0 if -pos[2] < alt - 0.5 else 0.0
            if -pos[2] >= alt - 0.5:
                self.rtl_stage = "return"
        if self.rtl_stage == "return":
            d = home[:2] - pos[:2]
            dist = np.linalg.norm(d)
            vel[:2] = d / max(dist, 1e-6) * min(RTL_SPEED_M_S, dist)
            vel[2] = HOLD_POSITION_GAIN_PER_S * (-alt - pos[2])
            if dist < 1.0:
                self.rtl_stage = "descend"
        if self.rtl_stage == "descend":
            vel[:2] = HOLD_POSITION_GAIN_PER_S * (home[:2] - pos[:2])
            vel[2] = self.sc.autopilot.land_speed_m_s
        return vel, None, 0.0

    # ------------------------------------------------------------------ step

    def step(self, dt: float, now: float) -> None:
        self.wind_now = self.wind.step(dt)
        self.gps_err = self.gps.step(dt)
        s = self.vehicle.s
        was_on_ground = s.on_ground
        vel_sp, yaw_sp, yaw_rate_sp = self._mode_setpoint(now) if self.armed else (np.zeros(3), None, 0.0)
        self.vel_sp = vel_sp
        self.vehicle.step(dt, vel_sp, yaw_sp, yaw_rate_sp, self.wind_now, self._vel_est(), self.armed)
        if s.on_ground and not was_on_ground:
            err = s.pos[:2] - self.pad_position(now)[:2]
            self.record["touchdown"] = {
                "t": now, "north_m": float(s.pos[0]), "east_m": float(s.pos[1]),
                "error_north_m": float(err[0]), "error_east_m": float(err[1]),
                "error_m": float(np.linalg.norm(err)), "mode": self.mode,
                "yaw_error_deg": math.degrees(math.atan2(math.sin(s.yaw - self.pad_heading), math.cos(s.yaw - self.pad_heading))),
                "obstacles": self.obstacles.state(now)[:len(self.sc.obstacles)].tolist(),
            }
            self._event(f"touchdown {np.linalg.norm(err):.3f} m from the pad centre")
        was_landed = self.landed
        if self.sc.autopilot.land_detector == "px4":
            self.landed = self._px4_land_detector(dt, now, vel_sp)
        else:  # on the ground and not commanded up, for a while
            if s.on_ground and self.armed and vel_sp[2] >= -0.2:
                self.on_ground_since = self.on_ground_since or now
            elif not s.on_ground:
                self.on_ground_since = None
            self.landed = self.on_ground_since is not None and now - self.on_ground_since >= LANDED_CONFIRM_S
        if self.landed and not was_landed:
            self.landed_since = now
            self._event("landing detected")
        if self.armed and self.landed and now - self.landed_since >= self.sc.autopilot.auto_disarm_s:
            self._disarm("auto-disarm after landing")

    def _px4_land_detector(self, dt: float, now: float, vel_sp: np.ndarray) -> bool:
        """PX4's multicopter land detector (MulticopterLandDetector), reduced to what decides it
        here: ground contact needs a commanded descent (>= 1.1 x LNDMC_Z_VEL_MAX), no vertical
        or horizontal movement and low thrust, which the velocity loop reaches only by winding
        down against the ground (P and I on the vertical speed error); landed once that has held
        through the three hysteresis stages (LNDMC_TRIG_TIME / 3 each). Hovering on the ground
        with no descent commanded is never a landing, as on PX4."""
        ap, s = self.sc.autopilot, self.vehicle.s
        if not self.armed:
            return True
        if self.landed and s.on_ground:
            return True  # PX4 widens its thresholds once landed
        vel = self._vel_est()
        if s.on_ground and vel_sp[2] > 0.0:
            self.ground_push_m += vel_sp[2] * dt
        else:
            self.ground_push_m = 0.0
        thrust_deficit = (self.sc.airframe.vertical_velocity_gain_per_s * max(vel_sp[2] - vel[2], 0.0)
                          + PX4_Z_VEL_I_ACC_PER_S * self.ground_push_m)
        low_thrust = s.on_ground and thrust_deficit >= PX4_LOW_THRUST_DEFICIT_M_S2
        contact = (low_thrust and vel_sp[2] >= 1.1 * ap.lndmc_z_vel_max_m_s and abs(vel[2]) < ap.lndmc_z_vel_max_m_s
                   and math.hypot(vel[0], vel[1]) < ap.lndmc_xy_vel_max_m_s)
        if not contact:
            self.contact_since = None
            return False
        self.contact_since = self.contact_since or now
        return now - self.contact_since >= ap.lndmc_trig_time_s

    def _link_dropped(self, now: float) -> bool:
        """Whether a scripted link outage is on now (nothing is sent, everything received is lost)."""
        height = -self.vehicle.s.pos[2]
        for i, drop in enumerate(self.sc.link_drops):
            if i not in self.link_drop_started:
                low = drop.below_height_m is None or height < drop.below_height_m
                late = drop.after_s is None or now - self.boot >= drop.after_s
                if low and late and self.mode == "OFFBOARD":
                    self.link_drop_started[i] = now
                    self._event(f"link drop for {drop.duration_s:.3f} s")
            start = self.link_drop_started.get(i)
            if start is not None and now - start < drop.duration_s:
                return True
        return False

    def _pilot_actions(self, dropped: bool) -> None:
        height = -self.vehicle.s.pos[2]
        for i, act in enumerate(self.sc.pilot):
            if i in self.fired_pilot_actions:
                continue
            low = act.below_height_m is None or height < act.below_height_m
            late = act.after_s is None or self._now() - self.boot >= act.after_s
            outage = not act.during_link_drop or dropped
            if self.mode == act.while_mode and low and late and outage:
                self.fired_pilot_actions.add(i)
                self._event(f"pilot switches to {act.set_mode}")
                self.set_mode(act.set_mode, "pilot")

    # ------------------------------------------------------------------ send

    def _custom_mode(self) -> int:
        main, sub = PX4_MODES[self.mode]
        return (main << 16) | (sub << 24)

    def _status_text(self, severity: int, text: str) -> None:
        """A STATUSTEXT to whoever listens; lost, like everything else, while the link is down."""
        self._event(f"statustext: {text}")
        if self.link_dropped_now or not self.conn.clients:
            return
        self.conn.mav.statustext_send(severity, text.encode()[:50])

    def _send_autopilot_version(self) -> None:
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
        self.conn.mav.autopilot_version_send(caps, 0x010F0000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1)

    def _send(self, name: str) -> None:
        m = self.conn.mav
        s = self.vehicle.s
        pos = self._pos_est()
        vel = self._vel_est()
        tb = self._boot_ms()
        if name == "HEARTBEAT":
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            state = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
            if self.failsafe and self.armed:
                state = mavlink.MAV_STATE_CRITICAL  # as PX4's HEARTBEAT stream reports vehicle_status.failsafe
            m.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, self._custom_mode(), state)
        elif name == "HIL_STATE_QUATERNION":
            lat, lon, alt = ned_to_geodetic(s.pos, self.home_ref)
            cr, sr = math.cos(s.roll / 2), math.sin(s.roll / 2)
            cp, sp = math.cos(s.pitch / 2), math.sin(s.pitch / 2)
            cy, sy = math.cos(s.yaw / 2), math.sin(s.yaw / 2)
            q = [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                 cr * cp * sy - sr * sp * cy]
            m.hil_state_quaternion_send(int(self.clock_s() * 1e6), q, 0.0, 0.0, s.yaw_rate, int(lat * 1e7), int(lon * 1e7),
                                        int(alt * 1000), int(s.vel[0] * 100), int(s.vel[1] * 100), int(s.vel[2] * 100),
                                        0, 0, 0, 0, 0)
        elif name == "CURRENT_MODE":
            custom = self._custom_mode()
            m.current_mode_send(0, custom, custom)
            self.current_mode_sent = self.mode
        elif name == "GLOBAL_POSITION_INT":
            lat, lon, alt = ned_to_geodetic(pos, self.home_ref)
            m.global_position_int_send(tb, int(lat * 1e7), int(lon * 1e7), int(alt * 1000), int(-pos[2] * 1000),
                                       int(vel[0] * 100), int(vel[1] * 100), int(vel[2] * 100),
                                       int(math.degrees(s.yaw) % 360 * 100))
        elif name == "LOCAL_POSITION_NED":
            m.local_position_ned_send(tb, *(float(x) for x in pos), *(float(x) for x in vel))
        elif name == "ATTITUDE":
            m.attitude_send(tb, *self._tilt_est(), s.yaw, 0.0, 0.0, s.yaw_rate)
        elif name == "EXTENDED_SYS_STATE":
            if self.landed or not self.armed and s.on_ground:
                landed = mavlink.MAV_LANDED_STATE_ON_GROUND
            elif self.mode in ("LAND", "PRECLAND"):
                landed = mavlink.MAV_LANDED_STATE_LANDING
            else:
                landed = mavlink.MAV_LANDED_STATE_IN_AIR
            m.extended_sys_state_send(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)
        elif name == "HOME_POSITION":
            lat, lon, alt = self.home_ref
            m.home_position_send(int(lat * 1e7), int(lon * 1e7), int(alt * 1000), 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
        elif name == "SYS_STATUS":
            m.sys_status_send(SENSORS_PRESENT, SENSORS_PRESENT, SENSORS_PRESENT, 300, 15800, 1200, 80, 0, 0, 0, 0, 0, 0)
        elif name == "BATTERY_STATUS":
            volts = [3950] * 4 + [65535] * 6
            m.battery_status_send(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 2500, volts, 1200, -1, -1, 80)
        elif name == "GPS_RAW_INT":
            lat, lon, alt = ned_to_geodetic(pos, self.home_ref)
            speed = float(np.linalg.norm(vel[:2]))
            cog = int(math.degrees(math.atan2(vel[1], vel[0])) % 360 * 100) if speed > 0.1 else 65535
            m.gps_raw_int_send(int(time.time() * 1e6), 3, int(lat * 1e7), int(lon * 1e7), int(alt * 1000),
                               80, 120, int(speed * 100), cog, 14)
        elif name == "DISTANCE_SENSOR":
            rf = self.sc.rangefinder
            now = self._now()
            if not rf.enabled or self._fault_on("rangefinder_dropout", now):
                return
            tilt = math.cos(s.roll) * math.cos(s.pitch)
            dist = -s.pos[2] / max(tilt, 0.3) + self.rng.normal(0.0, rf.noise_m)
            if self._fault_on("rangefinder_spikes", now) and self.rng.random() < 1 / 3:
                dist = float(self.rng.uniform(0.1, rf.max_distance_m))
            if dist > rf.max_distance_m:
                dist = rf.max_distance_m + 1.0  # out of range, as a real rangefinder reports
            m.distance_sensor_send(tb, 10, int(rf.max_distance_m * 100), int(max(dist, 0.1) * 100),
                                   mavlink.MAV_DISTANCE_SENSOR_LASER, 0, mavlink.MAV_SENSOR_ROTATION_PITCH_270, 255)

    def _send_due(self, now: float) -> None:
        if not self.conn.clients:
            return  # nobody has spoken to us yet, so there is nobody to answer
        for name, hz in self.stream_hz.items():
            if hz <= 0 or now < self.next_send[name]:
                continue
            if name == "CURRENT_MODE" and self.current_mode_sent == self.mode and hz > 2.0 \
                    and now < self.next_send[name] + 0.5 - 1.0 / hz:
                continue  # PX4 sends it when its status changes (published at about 2 Hz otherwise)
            self.next_send[name] = now + 1.0 / hz
            self._send(name)

    def _publish_truth(self, now: float) -> None:
        s = self.vehicle.s
        if self.truth_out is not None:
            obstacles = self.obstacles.state(now)
            with self.truth_out.get_lock():
                self.truth_out[:] = [now, *s.pos, *s.vel, s.roll, s.pitch, s.yaw, float(s.on_ground), float(self.armed),
                                     *self.pad_position(now)[:2], self.pad_heading, *obstacles.ravel(),
                                     *self.intruders.state(now).ravel()]
        if now - self.last_traj >= TRAJECTORY_PERIOD_S:
            self.last_traj = now
            self.record["trajectory"].append(
                (now, *map(float, s.pos), *map(float, s.vel), float(s.yaw), self.mode, bool(self.armed))
            )
            if self.sc.obstacles:
                self.record["obstacles"].append((now, self.obstacles.state(now)[:len(self.sc.obstacles)].tolist()))
            if self.sc.intruders:
                self.record["intruders"].append((now, self.intruders.state(now)[:len(self.sc.intruders)].tolist()))

    # ------------------------------------------------------------------ main loop

    def run(self, should_stop, commands=None) -> dict:
        sim_t = self._now()
        last_loop = sim_t
        while not should_stop():
            now = self._now()
            if now - last_loop > LOOP_STALL_S:
                self.record["loop_stalls"].append((now, now - last_loop - PHYSICS_DT_S))
            last_loop = now
            dropped = self._link_dropped(now)
            while (msg := self.conn.recv_match(blocking=False)) is not None:
                if not dropped:
                    self._handle(msg)
            if commands is not None:
                for cmd in commands():
                    if cmd[0] == "pilot_set_mode":
                        self._event(f"pilot switches to {cmd[1]}")
                        self.set_mode(cmd[1], "pilot")
            steps = 0
            while sim_t + PHYSICS_DT_S <= now and steps < 40:
                sim_t += PHYSICS_DT_S
                steps += 1
                self.step(PHYSICS_DT_S, sim_t)
            if steps == 40:
                sim_t = now  # we fell behind (machine stalled): do not try to catch up forever
            self._pilot_actions(dropped)
            self._vehicle_faults(now)
            self.link_dropped_now = dropped
            self.obstacles.step(now, -self.vehicle.s.pos[2], now - self.boot)
            self.intruders.step(now, -self.vehicle.s.pos[2], now - self.boot)
            if not dropped:
                self._send_due(now)
            self._publish_truth(now)
            time.sleep(max(0.0, sim_t + PHYSICS_DT_S - self._now()))
        self.conn.close()
        return self.record
