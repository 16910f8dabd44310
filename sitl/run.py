"""One simulated landing: fake autopilot + simulated camera + the very same landing code."""

from __future__ import annotations

import asyncio
import logging
import os
from dataclasses import dataclass
from pathlib import Path

from companion.config import CameraConfig, LoadedMission, load_camera
from companion.daemon import fly_landing
from companion.landing.phases import LandingResult
from companion.sensors.frames import VideoRecorder
from companion.vehicle.mavsdk_link import MavsdkLink

from .camera import GroundTruthObstacleDetector, SimulatedCamera
from .ground_node import SimulatedGroundNode, free_udp_port
from .harness import SimulatedVehicle
from .host import FreezeWatch, pin, split_cores
from .record import FlightRecord
from .scenario import Scenario

log = logging.getLogger(__name__)
SETTLE_AFTER_LANDING_S = 0.5


@dataclass
class SimOutcome:
    result: LandingResult | None
    record: FlightRecord
    error: str | None = None
    ground_node: dict | None = None  # the simulated observer node's record, where the scenario has one

    @property
    def landing_error_m(self) -> float | None:
        return self.record.landing_error_m

    def summary(self) -> dict:
        r = self.result
        out = {
            "outcome": r.outcome.value if r else "error",
            "reason": r.reason if r else self.error,
            "landing_error_m": None if self.landing_error_m is None else round(self.landing_error_m, 4),
            "retries": r.retries if r else None,
            "holds": r.holds if r else None,
            "duration_s": round(r.ended_t - r.started_t, 2) if r else None,
            "time_per_phase_s": {k: round(v, 2) for k, v in r.time_per_phase().items()} if r else {},
            "phases": [t.phase.value for t in r.transitions] if r else [],
            "transitions": [{"t": round(t.t - r.started_t, 2), "phase": t.phase.value, "reason": t.reason}
                            for t in r.transitions] if r else [],
            "height_sources": r.height_sources if r else {},
            "perception": r.perception if r else {},
            "safety": r.safety if r else {},
            "landing_estimate": r.landing_estimate if r else {},
        }
        out["autopilot"] = self.record.summary()
        if self.ground_node is not None:
            out["ground_node"] = {"frames": self.ground_node["frames"], "reports": len(self.ground_node["reports"])}
        return out


def with_traffic_url(loaded: LoadedMission, url: str) -> LoadedMission:
    """The mission listening for traffic on url (the simulated ground node's reports)."""
    m = loaded.mission
    traffic = m.safety.traffic.model_copy(update={"enabled": True, "url": url})
    safety = m.safety.model_copy(update={"traffic": traffic})
    return loaded.model_copy(update={"mission": m.model_copy(update={"safety": safety})})


def true_camera(loaded: LoadedMission, scenario: Scenario, scenario_path: Path) -> CameraConfig:
    if scenario.camera.config is None:
        return loaded.camera
    return load_camera((scenario_path.parent / scenario.camera.config).resolve())


async def simulate(loaded: LoadedMission, scenario: Scenario, scenario_path: Path, safety=None,
                   on_transition=None, on_started=None, recorder=None, stop_requested=None,
                   video_path: Path | None = None) -> SimOutcome:
    """video_path: also record the camera stream the companion received (for `companion replay`)."""
    companion_cores, sim_cores = split_cores()
    own_cores = os.sched_getaffinity(0) if companion_cores else None
    watch = FreezeWatch(companion_cores).start()
    # The vehicle and the camera start side by side (each takes a second or two to set up).
    vehicle = SimulatedVehicle(scenario, loaded).launch()
    pin(0, companion_cores)  # this process runs the companion, as its own computer would
    camera = video = node = link = None
    result, error = None, None
    try:
        camera = SimulatedCamera(vehicle, true_camera(loaded, scenario, scenario_path), loaded.vehicle.camera_mount,
                                 loaded.mission.pad, scenario).launch()
        vehicle.wait_started()
        pin(vehicle.pid, sim_cores)
        if scenario.ground_node is not None:
            # The node by the pad reports traffic straight to the companion's listener.
            port = free_udp_port()
            loaded = with_traffic_url(loaded, f"udpin:127.0.0.1:{port}")
            node = SimulatedGroundNode(vehicle.truth_array, scenario, scenario_path, vehicle.pad_ned, vehicle.home_ref,
                                       [f"udpout:127.0.0.1:{port}"]).start()
            pin(node.pid, sim_cores)
        camera.wait_started()
        pin(camera.pid, sim_cores)
        if video_path is not None:
            video = camera.frames.tap = VideoRecorder(video_path, scenario.camera.fps)
        if on_started is not None:
            on_started(vehicle)
        link = MavsdkLink(vehicle.url, loaded.mission.link)
        await link.connect()
        obstacle_cfg = loaded.mission.safety.obstacles
        detector = GroundTruthObstacleDetector(camera, set(obstacle_cfg.classes)) \
            if obstacle_cfg.source == "ground_truth" else None
        result = await asyncio.wait_for(fly_landing(loaded, link, camera.frames, safety, on_transition, recorder,
                                                    stop_requested, detector), scenario.time_limit_s)
        await asyncio.sleep(SETTLE_AFTER_LANDING_S)
    except TimeoutError:
        error = f"scenario time limit of {scenario.time_limit_s:.0f} s reached"
    finally:
        if link is not None:
            await link.close()
        if camera is not None:
            camera.stop()
        node_record = node.stop() if node is not None else None
        if video is not None:
            video.close()
        freezes = watch.stop()
        pin(0, own_cores)
        if vehicle.started:
            record = vehicle.stop()
            record.raw["companion_core_freezes"] = freezes
        else:  # it failed to start, or something before it did: that error goes on
            vehicle.kill()
    outcome = SimOutcome(result, record, error, node_record)
    if recorder is not None:
        traj = record.raw["trajectory"][::5]
        recorder.close(outcome.summary(), {"trajectory": [row[:4] for row in traj], "pad_ned": record.raw["pad_ned"],
                                           "touchdown": record.touchdown})
    return outcome
