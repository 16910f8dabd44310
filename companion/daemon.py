"""Assembles one landing: vehicle link + frame source + perception + safety -> state machine."""

from __future__ import annotations

import contextlib
import math
import os
from pathlib import Path

import numpy as np

from .camera import CameraModel
from .config import LoadedMission
from .context import ContextBoard
from .errors import ConfigError, ModelFileError
from .estimation.ground import GroundProjector
from .landing.autopilot_landing import AutopilotLandingMachine
from .landing.phases import LandingResult, LandingStateMachine, Phase
from .pads import pad_geometry_of
from .perception.aruco_pad import ArucoPadDetector
from .perception.onnx_models import DEFAULT_OBSTACLE_LABELS, DEFAULT_OBSTACLE_MODEL, OnnxDetector, load_labels
from .perception.tiling import TiledDetector
from .pipeline import LandingZonePerception, ObstaclePerception, PerceptionPipeline
from .safety.checker import AlwaysClear, SafetyChecker
from .safety.landing_zone import LandingZoneCheck
from .safety.monitor import PadSafetyMonitor
from .safety.occlusion import PadSurfaceCheck
from .safety.traffic import TrafficWatch
from .sensors.frames import FrameSource
from .vehicle.adsb import TrafficListener
from .vehicle.landing_target import pymavlink_url, url_problem

OBSTACLE_PHASES = {Phase.ALIGN_YAW, Phase.CENTER_DESCEND, Phase.SAFETY_HOLD, Phase.TOUCHDOWN, Phase.LINK_LOST}
OBSTACLE_PHASE_NAMES = {p.value for p in OBSTACLE_PHASES}
# The landing-zone check is cheap: it looks from the approach on (flying sideways to the pad gives the
# most parallax of the landing), for the first evidence high up.
ZONE_PHASE_NAMES = OBSTACLE_PHASE_NAMES | {Phase.GPS_RETURN.value, Phase.ACQUIRE.value}


def pad_geometry(loaded: LoadedMission):
    return pad_geometry_of(loaded.mission.pad)


def make_pad_detector(loaded: LoadedMission):
    """The mission's pad sensor (one place per pad type)."""
    camera = CameraModel.from_config(loaded.camera)
    pad = loaded.mission.pad
    if pad.type == "aruco":
        return ArucoPadDetector(pad_geometry(loaded), camera)
    if pad.type == "pattern":
        from .perception.pattern_pad import DEFAULT_PATTERN_MODEL, PatternPadDetector

        cfg = pad.pattern
        model = (loaded.path.parent / cfg.model).resolve() if cfg.model else DEFAULT_PATTERN_MODEL
        threads = min(cfg.threads, len(os.sched_getaffinity(0)))
        with model_named_by(loaded, "pad.pattern.model", model):
            return PatternPadDetector(pad_geometry(loaded), camera, model, cfg.score_threshold,
                                      cfg.acquisition_input_size, cfg.tracking_input_size, threads, cfg.tracking_window_px)
    raise ValueError(f"unknown pad type {pad.type!r}")


def make_obstacle_detector(loaded: LoadedMission):
    """The mission's obstacle detector (None: none configured). The simulator supplies its own
    ground-truth detector; anywhere else asking for it is a configuration error."""
    safety = loaded.mission.safety
    cfg = safety.obstacles
    if not safety.enabled or cfg.source == "none":
        return None
    if cfg.source == "ground_truth":
        raise ConfigError(loaded.path, "safety.obstacles.source", cfg.source,
                          "the ground-truth detector exists only in `companion sim`")
    base = loaded.path.parent
    model = (base / cfg.model).resolve() if cfg.model else DEFAULT_OBSTACLE_MODEL
    labels_path = (base / cfg.labels).resolve() if cfg.labels else DEFAULT_OBSTACLE_LABELS
    with model_named_by(loaded, "safety.obstacles.labels", labels_path):
        model_labels = load_labels(Path(labels_path))
    mapping = cfg.label_mapping()
    if isinstance(cfg.label_map, dict):  # a preset may name labels that one export or another leaves out
        unknown = [k for k in mapping if k not in model_labels]
        if unknown:
            raise ConfigError(loaded.path, "safety.obstacles.label_map", unknown[0],
                              f"not a label of the model (labels in {labels_path})")
    labels = [mapping.get(name, name) for name in model_labels]
    after = ", after safety.obstacles.label_map" if mapping else ""
    for field in ("classes", "print_lookalikes"):
        unknown = [c for c in getattr(cfg, field) if c not in labels]
        # Left at their defaults (COCO's names), they apply to another model where its labels match.
        if unknown and field in cfg.model_fields_set:
            raise ConfigError(loaded.path, f"safety.obstacles.{field}", unknown[0],
                              f"not a class of the model (labels in {labels_path}{after})")
    wanted = {c for c in cfg.classes if c in labels}
    if "classes" not in cfg.model_fields_set and "person" not in labels:
        # Default classes on another model: its people would pass unseen (VisDrone calls them pedestrian).
        raise ConfigError(loaded.path, "safety.obstacles.label_map", str(cfg.label_map or "{}"),
                          f"the model has no 'person' label (labels in {labels_path}{after}): map its people to "
                          f"it (label_map: visdrone, or {{its_label: person}}), or name safety.obstacles.classes")
    threads = min(cfg.threads, len(os.sched_getaffinity(0)))
    with model_named_by(loaded, "safety.obstacles.model", model):
        detector = OnnxDetector(model, labels, cfg.format, threads, cfg.score_threshold, wanted=wanted,
                                input_size=cfg.input_size)
    if not cfg.tiles.enabled:
        return detector
    try:
        return TiledDetector(detector, cfg.tiles.overlap_px, cfg.tiles.whole_frame)
    except ValueError as exc:  # the tiles' own rule, named as the mission field
        raise ConfigError(loaded.path, "safety.obstacles.tiles.overlap_px", str(cfg.tiles.overlap_px), str(exc)) from None


@contextlib.contextmanager
def model_named_by(loaded: LoadedMission, field: str, path: Path):
    """A model or label file that cannot be used, reported as the mission field that named it."""
    try:
        yield
    except ModelFileError as exc:
        raise ConfigError(loaded.path, field, str(path), str(exc).removeprefix(f"{path}: ")) from None


def check_side_connections(loaded: LoadedMission, connect_url: str) -> None:
    """Every second connection the mission will open (traffic, LANDING_TARGET, ground-station
    commands), given or derivable from the MAVSDK URL, and well formed: before connecting."""
    m = loaded.mission
    wanted = []
    if m.safety.enabled and m.safety.traffic.enabled:
        wanted.append(("safety.traffic.url", m.safety.traffic.url))
    if m.control == "landing_target":
        wanted.append(("landing_target.url", m.landing_target.url))
    if m.trigger.when == "command":
        wanted.append(("trigger.command_url", m.trigger.command_url))
    for field, url in wanted:
        if url is None:
            # LANDING_TARGET goes through MAVSDK's own connection. Traffic and ground-station
            # commands come from other systems (an observer node, a ground station), which
            # MAVSDK's connection to the autopilot does not pass on: they need a URL, or a
            # second client beside a udpout:// one (not on PX4, which answers one per port).
            if field != "landing_target.url" and pymavlink_url(connect_url) is None:
                raise ConfigError(loaded.path, field, None, "needed unless --connect is a udpout:// URL", has_value=False)
            continue
        problem = url_problem(url, "pymavlink")
        if problem:
            raise ConfigError(loaded.path, field, url, problem)


async def fly_landing(loaded: LoadedMission, link, frames: FrameSource, safety: SafetyChecker | None = None,
                      on_transition=None, recorder=None, stop_requested=None, obstacle_detector=None,
                      pad_detector=None) -> LandingResult:
    """Run one landing on a connected link; returns when the landing has ended, one way or another.

    safety: a checker to use instead of the mission's own (tests); obstacle_detector: one to use
    instead of the mission's model (the simulator's ground truth); pad_detector: one made (and
    its model checked) before connecting."""
    m = loaded.mission
    camera = CameraModel.from_config(loaded.camera)
    monitor = None
    traffic = None
    # The state machine publishes its phase and the expected pad here each tick; safety and
    # obstacle perception read it (no callbacks into the state machine).
    board = ContextBoard()
    if safety is None and m.safety.enabled:
        detector = obstacle_detector if obstacle_detector is not None else make_obstacle_detector(loaded)
        traffic = open_traffic(loaded, link)
        monitor = PadSafetyMonitor(m.safety, pad_geometry(loaded).size_m, lambda: pad_pose(pipeline, math.radians(m.pad.heading_deg)),
                                   detector is not None, traffic and TrafficWatch(m.safety.traffic, traffic, lambda: own_fix(link)),
                                   board)
        safety = monitor
    pipeline = PerceptionPipeline(frames, pad_detector or make_pad_detector(loaded), link.history, loaded.vehicle.camera_mount,
                                  m.estimation, camera, link.rangefinder, recorder,
                                  PadSurfaceCheck(pad_geometry(loaded), camera) if monitor else None, monitor)
    watchers = []
    if monitor is not None and detector is not None:
        # Obstacles matter from the descent on; flying to the pad, the detector idles.
        def active():
            return board.latest.phase in OBSTACLE_PHASE_NAMES

        watchers.append(ObstaclePerception(frames, detector, link.history, GroundProjector(camera, loaded.vehicle.camera_mount),
                                           monitor, pipeline, lambda: ground_down(pipeline), m.safety.margin_m,
                                           m.safety.obstacles.rate_hz, recorder, active, m.safety.obstacles.print_lookalikes))
    if monitor is not None and m.safety.zone.enabled:
        def zone_active():
            return board.latest.phase in ZONE_PHASE_NAMES

        zone = m.safety.zone
        watchers.append(LandingZonePerception(
            frames, LandingZoneCheck(camera, loaded.vehicle.camera_mount, zone), link.history, monitor,
            lambda: pad_pose(pipeline, math.radians(m.pad.heading_deg)), lambda: ground_down(pipeline),
            pad_geometry(loaded).size_m, m.safety.margin_m + zone.watch_m, zone.rate_hz, recorder, zone_active,
            pad_moves=m.estimation.pad_motion == "moving", expected_pad=lambda: expected_pad(board, m),
            pad_velocity=lambda: None if pipeline.estimate is None else pipeline.estimate.velocity_ne))
    pipeline.start()
    for w in watchers:
        w.start()
    try:
        # The companion flies (offboard), or the autopilot's precision landing does (landing_target).
        kind = AutopilotLandingMachine if m.control == "landing_target" else LandingStateMachine
        machine = kind(loaded, link, pipeline, safety or AlwaysClear(), on_transition, recorder, stop_requested, watchers,
                       board)
        return await machine.run()
    finally:
        for w in watchers:
            await w.stop()
        await pipeline.stop()
        if traffic is not None:
            traffic.close()


def open_traffic(loaded: LoadedMission, link) -> TrafficListener | None:
    """The ADSB_VEHICLE listener of safety.traffic, open; None where traffic is off."""
    cfg = loaded.mission.safety.traffic
    if not cfg.enabled:
        return None
    url = cfg.url or pymavlink_url(link.url)
    if url is None:
        raise ConfigError(loaded.path, "safety.traffic.url", None, "needed unless the MAVSDK URL is udpout://",
                          has_value=False)
    return TrafficListener(url).open()


def own_fix(link):
    """((north, east, down), (lat, lon, alt AMSL)) of the vehicle now, from telemetry; None without a fix."""
    t = link.telemetry
    pos = np.asarray(t.position_ned, float)
    if not np.all(np.isfinite(pos)) or not math.isfinite(t.latitude_deg):
        return None
    return pos, (t.latitude_deg, t.longitude_deg, t.absolute_altitude_m)


def pad_pose(pipeline: PerceptionPipeline, configured_heading_rad: float = 0.0):
    est = pipeline.estimate
    if est is None:
        return None
    return est.position_ned[:2], est.heading if est.heading_known else configured_heading_rad


def expected_pad(board: ContextBoard, mission):
    """((north, east, down), heading rad) where the mission says the pad is, or None."""
    ned = board.latest.pad_expected_ned
    return None if ned is None else (np.asarray(ned, float), math.radians(mission.pad.heading_deg))


def ground_down(pipeline: PerceptionPipeline):
    est = pipeline.estimate
    return None if est is None else float(est.position_ned[2])
