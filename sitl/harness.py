"""Runs the fake autopilot in its own process and hands out what the companion may use.

The companion gets a MAVLink URL and a frame source (the simulated camera); the test or the
`sim` command gets the truth, the pilot stand-in and, at the end, the flight record. The
autopilot has a process of its own so that its clock and logs do not wait on the companion.
"""

from __future__ import annotations

import math
import multiprocessing as mp
from dataclasses import dataclass

import numpy as np

from companion.config import LoadedMission
from companion.geometry import geodetic_to_ned

from .obstacles import FIELDS_PER_INTRUDER, FIELDS_PER_OBSTACLE, MAX_INTRUDERS, MAX_OBSTACLES
from .record import FlightRecord
from .scenario import Scenario

VEHICLE_TRUTH_FIELDS = 15
OBSTACLE_TRUTH_FIELDS = MAX_OBSTACLES * FIELDS_PER_OBSTACLE
TRUTH_FIELDS = VEHICLE_TRUTH_FIELDS + OBSTACLE_TRUTH_FIELDS + MAX_INTRUDERS * FIELDS_PER_INTRUDER
START_TIMEOUT_S = 20.0


@dataclass(frozen=True)
class TruthSample:
    t: float
    pos: np.ndarray
    vel: np.ndarray
    roll: float
    pitch: float
    yaw: float
    on_ground: bool
    armed: bool
    pad_ned: np.ndarray
    obstacles: np.ndarray  # (MAX_OBSTACLES, 4): active, north, east, heading
    intruders: np.ndarray  # (MAX_INTRUDERS, 5): active, north, east, down, heading


def read_truth(array) -> TruthSample:
    with array.get_lock():
        v = list(array[:])
    k = VEHICLE_TRUTH_FIELDS + OBSTACLE_TRUTH_FIELDS
    obstacles = np.array(v[VEHICLE_TRUTH_FIELDS:k]).reshape(MAX_OBSTACLES, FIELDS_PER_OBSTACLE)
    intruders = np.array(v[k:]).reshape(MAX_INTRUDERS, FIELDS_PER_INTRUDER)
    return TruthSample(v[0], np.array(v[1:4]), np.array(v[4:7]), v[7], v[8], v[9], v[10] > 0.5, v[11] > 0.5,
                       np.array([v[12], v[13], 0.0]), obstacles, intruders)


def _autopilot_main(scenario_json: str, pad_ned, pad_heading, start_ned, start_yaw, truth, pipe) -> None:
    from .autopilot import FakeAutopilot

    scenario = Scenario.model_validate_json(scenario_json)
    ap = FakeAutopilot(scenario, pad_ned, pad_heading, start_ned, start_yaw, truth_out=truth)
    pipe.send(("ready", ap.port))
    state = {"stop": False}

    def commands():
        out = []
        while pipe.poll():
            msg = pipe.recv()
            if msg[0] == "stop":
                state["stop"] = True
            else:
                out.append(msg)
        return out

    def should_stop():
        return state["stop"]

    record = ap.run(should_stop, commands)
    pipe.send(("record", record))


class SimulatedVehicle:
    def __init__(self, scenario: Scenario, mission: LoadedMission):
        self.scenario = scenario
        self.mission = mission
        pad = mission.mission.pad
        home = scenario.home
        self.home_ref = (home.latitude_deg, home.longitude_deg, home.altitude_amsl_m)
        surveyed = geodetic_to_ned(pad.latitude_deg, pad.longitude_deg, home.altitude_amsl_m, self.home_ref)
        self.pad_ned = np.array([surveyed[0] + scenario.pad.survey_error_north_m,
                                 surveyed[1] + scenario.pad.survey_error_east_m, 0.0])
        self.pad_heading = math.radians(pad.heading_deg + scenario.pad.heading_error_deg)
        st = scenario.start
        self.start_ned = np.array([surveyed[0] + st.north_m, surveyed[1] + st.east_m, -st.height_m])
        self.start_yaw = math.radians(st.heading_deg)
        ctx = mp.get_context("spawn")
        self._truth = ctx.Array("d", TRUTH_FIELDS)
        self._pipe, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_autopilot_main,
            args=(scenario.model_dump_json(), self.pad_ned.tolist(), self.pad_heading, self.start_ned.tolist(),
                  self.start_yaw, self._truth, child),
            daemon=True, name="fake-autopilot",
        )
        self.port: int | None = None
        self._record: FlightRecord | None = None

    def start(self) -> SimulatedVehicle:
        return self.launch().wait_started()

    def launch(self) -> SimulatedVehicle:
        """Start the process without waiting for it (the other devices can start meanwhile)."""
        self._proc.start()
        return self

    def wait_started(self) -> SimulatedVehicle:
        """Until the autopilot listens on its port."""
        if not self._pipe.poll(START_TIMEOUT_S):
            self._proc.kill()
            raise RuntimeError("fake autopilot did not start")
        try:
            tag, port = self._pipe.recv()
        except EOFError:
            raise RuntimeError("fake autopilot exited during start-up (its traceback is above)") from None
        self.port = port
        return self

    @property
    def url(self) -> str:
        # The autopilot binds an ephemeral port; MAVSDK sends to it (see shared notes on udpin).
        return f"udpout://127.0.0.1:{self.port}"

    @property
    def pid(self) -> int:
        return self._proc.pid

    @property
    def truth_array(self):
        """The shared truth, for the simulator's other devices (the camera process)."""
        return self._truth

    def truth(self) -> TruthSample:
        return read_truth(self._truth)

    def pilot_set_mode(self, mode: str) -> None:
        """Act as the pilot: switch the flight mode from the 'RC' side."""
        self._pipe.send(("pilot_set_mode", mode))

    @property
    def started(self) -> bool:
        return self.port is not None

    def kill(self) -> None:
        """End a vehicle that was launched but never waited for (it has no record to give)."""
        if self._proc.is_alive():
            self._proc.kill()
        self._proc.join(timeout=5.0)

    def stop(self) -> FlightRecord:
        if self._record is not None:
            return self._record
        if not self.started:
            raise RuntimeError("fake autopilot stopped before it had started")
        self._pipe.send(("stop",))
        record = None
        if self._pipe.poll(10.0):
            tag, record = self._pipe.recv()
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.kill()
        if record is None:
            raise RuntimeError("fake autopilot did not return its record")
        self._record = FlightRecord(record)
        return self._record

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        if self._record is None and self._proc.is_alive():
            try:
                self.stop()
            except RuntimeError:
                pass
