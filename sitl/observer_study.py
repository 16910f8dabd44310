"""The ground node alone: the fake autopilot's world (its vehicle and the scenario's intruders)
seen by the simulated node, no landing. `companion observe --sim SCENARIO` prints the table of
true vs measured heights (in the form of the Ghost-YOLOv11n paper's Table 5) from it."""

from __future__ import annotations

import time
from pathlib import Path

from companion.config import LoadedMission

from .ground_node import SimulatedGroundNode, height_table, paired_heights
from .harness import SimulatedVehicle
from .host import pin, split_cores
from .scenario import Scenario

POLL_S = 0.2
INTRUDER_START_S = 3.0  # intruders have appeared this long after they are due


def intruders_done(vehicle: SimulatedVehicle, scenario: Scenario, started: float) -> bool:
    """Every intruder has flown its path and left, or the scenario's time limit has come."""
    elapsed = time.monotonic() - started
    if elapsed > scenario.time_limit_s:
        return True
    latest_start = max((o.appears_after_s or 0.0) for o in scenario.intruders) if scenario.intruders else 0.0
    if not scenario.intruders or elapsed < latest_start + INTRUDER_START_S:
        return False
    return not (vehicle.truth().intruders[:len(scenario.intruders), 0] > 0.5).any()


def observe_in_sim(loaded: LoadedMission, scenario: Scenario, scenario_path: Path, outputs=(), overrides=()) -> dict:
    """Run the node over the scenario; its record, with the paired heights and the table."""
    if scenario.ground_node is None:
        raise ValueError(f"scenario {scenario.name} has no ground_node")
    _companion_cores, sim_cores = split_cores()
    with SimulatedVehicle(scenario, loaded) as vehicle:
        pin(vehicle.pid, sim_cores)
        node = SimulatedGroundNode(vehicle.truth_array, scenario, scenario_path, vehicle.pad_ned, vehicle.home_ref,
                                   list(outputs), tuple(overrides)).start()
        started = time.monotonic()
        try:
            while not intruders_done(vehicle, scenario, started):
                time.sleep(POLL_S)
        finally:
            record = node.stop()
        record["flight"] = vehicle.stop().raw
    record["pairs"] = paired_heights(record)
    hovers = sorted({round(w.height_m - scenario.ground_node.height_m, 2) for o in scenario.intruders for w in o.path
                     if w.wait_s > 0})
    record["table"] = height_table(record["pairs"], hovers)
    return record


def format_height_table(rows) -> str:
    lines = ["(heights above the node's camera)", "true height m  reports  measured m  error % (median)  error % (worst)  horizontal error m",
             "-" * 86]
    for h, n, meas, med, worst, hor in rows:
        if n == 0:
            lines.append(f"{h:12.1f}  {0:7d}  {'(not seen)':>10}")
            continue
        lines.append(f"{h:12.1f}  {n:7d}  {meas:10.2f}  {med:16.1f}  {worst:15.1f}  {hor:18.2f}")
    return "\n".join(lines)
