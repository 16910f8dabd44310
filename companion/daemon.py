"""Assembles one landing: vehicle link + frame source + perception + safety -> state machine."""

from __future__ import annotations

from .camera import CameraModel
from .config import LoadedMission
from .landing.phases import LandingResult, LandingStateMachine
from .pads import ArucoPadGeometry
from .perception.aruco_pad import ArucoPadDetector
from .pipeline import PerceptionPipeline
from .safety.checker import SafetyChecker
from .sensors.frames import FrameSource


def make_pad_detector(loaded: LoadedMission):
    """The pad detector for the mission's pad type (one place to add pad types)."""
    pad = loaded.mission.pad
    camera = CameraModel.from_config(loaded.camera)
    if pad.type == "aruco":
        return ArucoPadDetector(ArucoPadGeometry.from_config(pad.aruco), camera)
    raise ValueError(f"unknown pad type {pad.type!r}")


async def fly_landing(loaded: LoadedMission, link, frames: FrameSource, safety: SafetyChecker | None = None,
                      on_transition=None, recorder=None, stop_requested=None) -> LandingResult:
    """Run one landing on a connected link; returns when the landing has ended, one way or another."""
    pipeline = PerceptionPipeline(frames, make_pad_detector(loaded), link.history, loaded.vehicle.camera_mount,
                                  loaded.mission.estimation, CameraModel.from_config(loaded.camera), link.rangefinder,
                                  recorder)
    pipeline.start()
    try:
        machine = LandingStateMachine(loaded, link, pipeline, safety, on_transition, recorder, stop_requested)
        return await machine.run()
    finally:
        await pipeline.stop()
