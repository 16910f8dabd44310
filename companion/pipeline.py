"""Perception: frame -> pad observation -> NED measurement -> target estimate, and, beside it,
frame -> obstacle detections -> ground footprints -> the safety monitor.

Each runs as its own asyncio task beside the state machine; detection runs in worker threads
(OpenCV and onnxruntime release the GIL), so the control loop keeps its rate whatever a frame
costs, and the obstacle detector (the slower one) never holds up the pad.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time

import cv2
import numpy as np

from .config import CameraMount, EstimationConfig
from .estimation.box_tracker import BoxTrack
from .estimation.camera_tilt import CameraTiltEstimator
from .estimation.ground import GroundProjector
from .estimation.obstacle_tracks import GroundFootprint
from .estimation.ranging import (
    RANGEFINDER_MAX_AGE_S,
    HeightChoice,
    camera_height_similar_triangles,
    choose_height,
    rangefinder_level_m,
)
from .estimation.target import PadMeasurement, TargetEstimate, TargetEstimator, measurement_from_observation
from .estimation.vehicle_state import StateHistory
from .geometry import camera_rotation_in_body, rot_ned_from_body
from .perception.pad import PadDetector, PadObservation
from .perception.pad_following import PadFollower
from .safety.landing_zone import LandingZoneCheck, zone_polygon
from .safety.monitor import PadLook, PadSafetyMonitor
from .safety.occlusion import PadSurfaceCheck
from .safety.overlap import boxes_overlap, footprint_on_ground, is_printed_feature
from .sensors.frames import FrameSource

log = logging.getLogger(__name__)

FRAME_WAIT_S = 0.5
# The pad's image box is tracked; once the track is established, a detection that fails its
# gate this many times in a row means the track is stale (the view changed), not the detection.
TRACK_ESTABLISHED_HITS = 5
TRACK_RESET_AFTER_REJECTS = 5
BORDER_PX = 3.0  # an obstacle box this close to the image border is cut by it
# The pad out of view, the rangefinder gives its level when the vehicle is this low and this close
# to the pad's centre (the pad under it, not the ground around it).
RANGEFINDER_OVER_PAD_MAX_M = 1.5
RANGEFINDER_OVER_PAD_RADIUS_M = 0.3
RANGEFINDER_SIGMA_M = 0.03
# An obstacle box this alike (IoU) to a printed feature the pad detector found is that print...
PRINT_MATCH_IOU = 0.5
# ...in a pad frame captured at most this far apart (the vehicle barely moves meanwhile).
PRINT_MATCH_MAX_DT_S = 0.3
# A landing-zone track this close to the zone's edge may have left it: its absence there is no proof.
ZONE_EDGE_M = 0.5
MOVING_PAD_EXCLUSION_M = 0.3


def _tilt(r_nb: np.ndarray) -> float:
    """The vehicle's tilt from level (rad), from its body-to-NED rotation."""
    return math.acos(max(-1.0, min(1.0, float(r_nb[2, 2]))))


class PerceptionPipeline:
    def __init__(self, frames: FrameSource, detector: PadDetector, history: StateHistory, mount: CameraMount,
                 estimation: EstimationConfig | None = None, camera=None, rangefinder=None, recorder=None,
                 surface_check: PadSurfaceCheck | None = None, monitor: PadSafetyMonitor | None = None):
        """camera: the CameraModel (for similar-triangles ranging); rangefinder: a callable
        returning (time, distance_m) of the latest downward rangefinder reading, or None;
        surface_check and monitor: the occlusion check, and where each look at the pad goes."""
        self.frames = frames
        self.detector = detector
        self.history = history
        self.mount = mount
        self.cfg = estimation or EstimationConfig()
        self.estimator = TargetEstimator(self.cfg.target_acceleration_m_s2, moving=self.cfg.pad_motion == "moving",
                                         frame_velocity_sigma_m_s=self.cfg.autopilot_velocity_error_m_s,
                                         frame_velocity_time_s=self.cfg.autopilot_velocity_error_time_s)
        self.last_frame_t = -math.inf
        self.last_observation: PadObservation | None = None
        self.last_detection_t = -math.inf  # capture time of the last detection (not a followed pose)
        self.last_measurement: PadMeasurement | None = None
        self.measured_arrival: float | None = None  # when the frame of the newest measurement arrived
        self.frames_processed = 0
        self.detections = 0
        self.error: BaseException | None = None
        self._task: asyncio.Task | None = None
        self._r_bc = camera_rotation_in_body(mount.yaw_deg)
        self.tilt = CameraTiltEstimator(self.cfg.camera_tilt_from_pad)
        self._lock = threading.Lock()  # detection thread writes, control loop reads
        self.camera = camera
        self.rangefinder = rangefinder
        self.recorder = recorder
        self.last_height: HeightChoice | None = None
        self.pad_track: BoxTrack | None = None
        self.rejected_by_track = 0
        self._track_rejects = 0
        self.height_sources: dict[str, int] = {}
        self.surface_check = surface_check
        self.monitor = monitor
        follow = camera is not None and self.cfg.pad_following_below_m > 0
        self.follower = PadFollower(camera, self.cfg.pad_following_below_m, self.cfg.pad_following_max_s) if follow else None

    @property
    def estimate(self) -> TargetEstimate | None:
        """The target estimate predicted to now."""
        with self._lock:
            return self.estimator.estimate(time.monotonic())

    def start(self) -> None:
        self.frames.start()
        self._task = asyncio.ensure_future(self._run())

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except BaseException:
                pass
        self.frames.stop()

    def process(self, image: np.ndarray, stamp: float) -> PadObservation | None:
        """One frame through detection and estimation (runs in a worker thread)."""
        pose = self.history.pose_at(stamp)
        r_nb_autopilot = rot_ned_from_body(pose.roll, pose.pitch, pose.yaw) if pose is not None else None
        r_nb = self.tilt.corrected(r_nb_autopilot) if pose is not None else None
        gravity = (r_nb @ self._r_bc).T @ np.array([0.0, 0.0, 1.0]) if r_nb is not None else None
        rangefinder = self._rangefinder_at(stamp)
        height = self._camera_height_hint(r_nb, rangefinder) if r_nb is not None else None
        obs = self.detector.detect(image, stamp, gravity, height)
        self.frames_processed += 1
        if obs is None or pose is None or not self._track_box(obs):
            self._report_look(image, stamp, None)
            followed = None
            if obs is None and pose is not None and self.follower is not None:
                followed = self.follower.follow(image, stamp, gravity)
            if followed is not None:
                self._add_followed(followed, pose, r_nb, stamp)
                return None
            if pose is not None and r_nb is not None:
                self._height_over_the_pad(stamp, pose, r_nb, rangefinder)
            if self.recorder is not None:
                self.recorder.frame(stamp, [], None, None)
            return None
        self._report_look(image, stamp, obs)
        if self.follower is not None:
            self.follower.detected(image, obs, gravity)
        self.tilt.update(obs.timestamp, obs, r_nb_autopilot, self._r_bc)
        m = self._with_chosen_height(measurement_from_observation(obs, pose, self.mount, r_nb), obs, pose, r_nb, gravity,
                                     rangefinder)
        with self._lock:
            self.last_observation = obs
            self.last_detection_t = obs.timestamp
            self.last_measurement = m
            self.detections += 1
            self.estimator.add(m)
            estimate = self.estimator.estimate()
        if self.recorder is not None:
            self.recorder.frame(stamp, obs.features_seen, estimate, self.last_height.source if self.last_height else None)
        return obs

    def _add_followed(self, obs: PadObservation, pose, r_nb: np.ndarray, stamp: float) -> None:
        """A pose the follower carried on: a measurement like a detection's (its height its own,
        from the print's growth in the image), but no look at the pad for the safety checks."""
        m = measurement_from_observation(obs, pose, self.mount, r_nb)
        with self._lock:
            self.last_measurement = m
            self.estimator.add(m)
            estimate = self.estimator.estimate()
        if self.recorder is not None:
            self.recorder.frame(stamp, [], estimate, "followed")

    @property
    def counters(self) -> dict[str, int]:
        """What perception did with the frames, for the flight summary."""
        followed = {} if self.follower is None else {"pad_followed": self.follower.followed, "following_lost": self.follower.lost}
        tilt = {"camera_tilt_updates": self.tilt.updates, "camera_tilt_mrad": round(self.tilt.error_rad * 1000)}
        return {"frames": self.frames_processed, "frames_repeated": getattr(self.frames, "repeated", 0), "pad_found": self.detections,
                "rejected_by_track": self.rejected_by_track, **followed, **tilt, **getattr(self.detector, "counters", {})}

    def _report_look(self, image: np.ndarray, stamp: float, obs: PadObservation | None) -> None:
        if self.monitor is None:
            return
        brightness = float(image[::16, ::16].mean())
        # The printed pad can be compared only with a full pose (a heading too).
        judge = obs is not None and obs.heading_known and self.surface_check is not None
        surface = self.surface_check.check(image, obs) if judge else None
        self.monitor.add_look(PadLook(stamp, obs is not None, brightness, surface))
        if surface is not None and surface.cells_covered and self.recorder is not None:
            self.recorder.event("pad_surface", f"{surface.cells_covered}/{surface.cells_judged} cells covered", capture_t=stamp)

    def _track_box(self, obs: PadObservation) -> bool:
        """Smooth the pad's image box (the Ghost-YOLOv11n paper's tracker); False for a detection that jumps off it."""
        if self.pad_track is None or self.pad_track.label != str(obs.features_seen):
            # A new set of features is a new box definition (the box is min/max of their corners).
            self.pad_track = BoxTrack(obs.box_px, obs.timestamp, str(obs.features_seen))
            self._track_rejects = 0
            return True
        self.pad_track.predict(obs.timestamp)
        if self.pad_track.update(obs.box_px):
            self._track_rejects = 0
            return True
        if self.pad_track.hits < TRACK_ESTABLISHED_HITS or self._track_rejects >= TRACK_RESET_AFTER_REJECTS:
            self.pad_track = BoxTrack(obs.box_px, obs.timestamp, str(obs.features_seen))
            self._track_rejects = 0
            return True
        self._track_rejects += 1
        self.rejected_by_track += 1
        return False

    def _rangefinder_at(self, stamp: float) -> float | None:
        """The rangefinder's distance (m) if its latest reading is of about the frame's time."""
        if self.rangefinder is None:
            return None
        reading = self.rangefinder()
        if reading is None or abs(reading[0] - stamp) >= RANGEFINDER_MAX_AGE_S:
            return None
        return reading[1]

    def _height_over_the_pad(self, stamp: float, pose, r_nb: np.ndarray, rangefinder_m: float | None) -> None:
        """The pad out of view right above it (the last half metre): the rangefinder still gives
        its level. Without it the height above the pad would follow the autopilot's vertical
        velocity, which PX4's SIH had 0.19 m/s off: the vehicle sank at a "hold" of its height."""
        level = rangefinder_level_m(rangefinder_m, _tilt(r_nb))
        if level is None or level > RANGEFINDER_OVER_PAD_MAX_M:
            return
        with self._lock:
            est = self.estimator.estimate(stamp)
            if est is None or np.linalg.norm(est.position_ned[:2] - pose.position_ned[:2]) > RANGEFINDER_OVER_PAD_RADIUS_M:
                return
            self.estimator.add_height(stamp, pose.position_ned[2] + level, RANGEFINDER_SIGMA_M)

    def _camera_height_hint(self, r_nb: np.ndarray, rangefinder_m: float | None) -> float | None:
        """The camera's height above the pad's plane by the rangefinder, which lets the detector
        tell part of a feature from the whole of it. Not the estimate's height: that comes from
        the same detector, and a wrong first range (the first, loose boxes from 30 m are 20-40 %
        short) would then reject every right one after it."""
        level = rangefinder_level_m(rangefinder_m, _tilt(r_nb))
        return None if level is None else level - self._offset_down(r_nb)

    def _offset_down(self, r_nb: np.ndarray) -> float:
        """How far below the vehicle's reference point the camera is, metres (NED down)."""
        return float((r_nb @ np.asarray(self.mount.offset_frd_m))[2])

    def _with_chosen_height(self, m: PadMeasurement, obs: PadObservation, pose, r_nb: np.ndarray, down_cam: np.ndarray,
                            rf: float | None) -> PadMeasurement:
        """Replace the measurement's height by the best source (PnP, similar triangles, rangefinder)."""
        offset_down = self._offset_down(r_nb)
        similar = None
        if self.camera is not None:
            cam_h = camera_height_similar_triangles(self.camera, obs.object_points, obs.image_points, down_cam)
            similar = None if cam_h is None else cam_h + offset_down
        choice = choose_height(m.height_above_pad_m, similar, len(obs.features_seen), rf, _tilt(r_nb), self.cfg.height_source)
        if self.last_height is None or choice.source != self.last_height.source:
            log.info("height above pad from %s (%.2f m)", choice.source, choice.height_m)
        self.last_height = choice
        self.height_sources[choice.source] = self.height_sources.get(choice.source, 0) + 1
        pad = m.pad_ned.copy()
        pad[2] = pose.position_ned[2] + choice.height_m
        return PadMeasurement(m.t, pad, m.pad_heading, choice.height_m, m.sigma_m)

    async def _run(self) -> None:
        seq = 0
        try:
            while True:
                frame = await self.frames.next_frame(seq, FRAME_WAIT_S)
                if frame is None:
                    continue  # a stalled camera shows as an old last_frame_t
                seq = frame.seq
                self.last_frame_t = frame.timestamp
                # Without latency compensation the frame is taken to show the world as it is
                # on arrival: the comparison case of the estimation tests.
                stamp = frame.timestamp if self.cfg.latency_compensation else frame.arrival
                before = self.last_measurement
                await asyncio.to_thread(self.process, frame.image, stamp)
                if self.last_measurement is not before:
                    self.measured_arrival = frame.arrival  # the frame -> setpoint latency counts from here
        except asyncio.CancelledError:
            raise
        except BaseException as exc:
            log.exception("perception failed")
            self.error = exc

    def frame_age(self) -> float:
        return time.monotonic() - self.last_frame_t


class NewestFrameWatcher:
    """A perception task that judges the newest frame at its own rate, in a worker thread, while
    active() says it matters; subclasses give process(image, stamp). Its failure (.error) is an
    internal failure of the landing."""

    def __init__(self, frames: FrameSource, rate_hz: float, active=None):
        self.frames = frames
        self.period = 1.0 / rate_hz
        self.active = active or (lambda: True)
        self.error: BaseException | None = None
        self.frames_processed = 0
        self._task: asyncio.Task | None = None

    def start(self) -> None:
        self._task = asyncio.ensure_future(self._run())

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except BaseException:
                pass

    def process(self, image: np.ndarray, stamp: float) -> None:
        raise NotImplementedError

    async def _run(self) -> None:
        seq = 0
        try:
            while True:
                frame = await self.frames.next_frame(seq, FRAME_WAIT_S)
                if frame is None:
                    continue
                seq = frame.seq
                started = time.monotonic()
                if self.active():
                    await asyncio.to_thread(self.process, frame.image, frame.timestamp)
                await asyncio.sleep(max(0.0, started + self.period - time.monotonic()))
        except asyncio.CancelledError:
            raise
        except BaseException as exc:
            log.exception("%s failed", type(self).__name__)
            self.error = exc


class ObstaclePerception(NewestFrameWatcher):
    """Frame -> obstacle detector -> footprints on the ground -> the safety monitor, at its own
    rate on the newest frame. Where a detection cannot be put on the ground (no pad estimate
    yet, a ray above the horizon), it is judged in the image against the pad's box."""

    def __init__(self, frames: FrameSource, detector, history: StateHistory, projector: GroundProjector,
                 monitor: PadSafetyMonitor, pad: PerceptionPipeline, ground_down_m, margin_m: float,
                 rate_hz: float, recorder=None, active=None, print_lookalikes=()):
        """ground_down_m(): the local down coordinate of the ground at the pad, or None.
        active(): whether obstacles matter now (not while flying to the pad): the detector
        idles otherwise, leaving the core to the control loop. print_lookalikes: the classes
        that a detection of the pad's own print may come as (safety.obstacles.print_lookalikes)."""
        super().__init__(frames, rate_hz, active)
        self.detector = detector
        self.history = history
        self.projector = projector
        self.monitor = monitor
        self.pad = pad
        self.ground_down_m = ground_down_m
        self.margin_m = margin_m
        self.recorder = recorder
        self.print_lookalikes = frozenset(print_lookalikes)
        self.print_detections = 0  # detections set aside as the pad's own print

    def process(self, image: np.ndarray, stamp: float) -> None:
        detections, printed = self._without_the_print(self.detector.detect(image, stamp), stamp)
        self.frames_processed += 1
        pose = self.history.pose_at(stamp)
        ground = self.ground_down_m()
        footprints, image_hits, in_view = [], [], None
        if pose is not None and ground is not None:
            view = self.projector.view_on_ground(pose, ground)
            if view is not None:
                hull = cv2.convexHull(view.astype(np.float32))
                in_view = lambda ne: cv2.pointPolygonTest(hull, (float(ne[0]), float(ne[1])), False) >= 0  # noqa: E731
        for d in detections:
            poly = None
            if pose is not None and ground is not None:
                poly = footprint_on_ground(d.box, lambda px: self.projector.to_ground(px, pose, ground))
                if not np.all(np.isfinite(poly)) or len(poly) < 3:
                    poly = None
            if poly is not None:
                footprints.append(GroundFootprint(poly, d.label, d.score, self._at_border(d.box)))
            elif self._over_pad_in_image(d.box, pose, ground):
                image_hits.append(d.label)
        tracks = self.monitor.add_detections(stamp, footprints, in_view, image_hits)
        if self.recorder is not None and (detections or tracks or printed):
            def logged(dets):
                return [(d.label, round(d.score, 2), [round(v, 1) for v in d.box]) for d in dets]

            self.recorder.obstacles(stamp, logged(detections), [(t.id, t.label, [round(float(v), 2) for v in t.position_ne],
                                                               [round(float(v), 2) for v in t.velocity_ne]) for t in tracks],
                                    logged(printed))

    def _without_the_print(self, detections: list, stamp: float) -> tuple[list, list]:
        """(obstacles, detections that are the pad's own print): a detection of a print-lookalike
        class whose box is a printed feature the pad detector found in a frame of about the same time."""
        obs = self.pad.last_observation
        if obs is None or not obs.feature_boxes_px or abs(obs.timestamp - stamp) > PRINT_MATCH_MAX_DT_S:
            return detections, []
        kept, printed = [], []
        for d in detections:
            is_print = d.label in self.print_lookalikes and is_printed_feature(d.box, obs.feature_boxes_px, PRINT_MATCH_IOU)
            (printed if is_print else kept).append(d)
        if printed:
            self.print_detections += len(printed)
            log.debug("%d detection(s) are the pad's print: %s", len(printed), [d.label for d in printed])
        return kept, printed

    def _at_border(self, box) -> bool:
        cam = self.projector.camera
        x1, y1, x2, y2 = box
        m = BORDER_PX
        return x1 <= m or y1 <= m or x2 >= cam.width - 1 - m or y2 >= cam.height - 1 - m

    def _over_pad_in_image(self, box, pose, ground) -> bool:
        obs = self.pad.last_observation
        if obs is None:
            return False
        # The margin in pixels at the pad's range.
        margin_px = self.margin_m * self.projector.camera.fx / max(obs.range_m, 0.1)
        return boxes_overlap(obs.box_px, box, margin_px)


class LandingZonePerception(NewestFrameWatcher):
    """Frame -> the class-agnostic landing-zone check (parallax and motion against the ground) ->
    footprints of what stands or moves near the pad -> the safety monitor."""

    def __init__(self, frames: FrameSource, check: LandingZoneCheck, history: StateHistory, monitor: PadSafetyMonitor,
                 pad_pose, ground_down_m, pad_size_m: float, reach_m: float, rate_hz: float, recorder=None, active=None,
                 pad_moves: bool = False, expected_pad=None, pad_velocity=None):
        """pad_pose(): ((north, east), heading rad) of the pad estimate, or None; ground_down_m(): the
        ground's local down coordinate, or None; expected_pad(): ((north, east, down), heading rad)
        where the mission says the pad is, or None, used until the camera has found it (the approach
        flies sideways: the most parallax of the whole landing); reach_m: how far beyond the pad's
        edge to judge (the margin and the ring watched around it); pad_moves: the pad's print moves
        (a moving pad), so it is not ground; pad_velocity(): its velocity (north, east m/s), or None."""
        super().__init__(frames, rate_hz, active)
        self.check = check
        self.history = history
        self.monitor = monitor
        self.pad_pose = pad_pose
        self.ground_down_m = ground_down_m
        self.pad_size_m = pad_size_m
        self.reach_m = reach_m
        self.recorder = recorder
        self.pad_moves = pad_moves
        self.expected_pad = expected_pad or (lambda: None)
        self.pad_velocity = pad_velocity or (lambda: None)

    def process(self, image: np.ndarray, stamp: float) -> None:
        self.frames_processed += 1
        pose, pad, ground = self.history.pose_at(stamp), self.pad_pose(), self.ground_down_m()
        if pad is None or ground is None:
            expected = self.expected_pad()
            if expected is not None:
                pad, ground = (np.asarray(expected[0][:2], float), expected[1]), float(expected[0][2])
        if pose is None or pad is None or ground is None:
            return
        zone = zone_polygon(pad[0], pad[1], self.pad_size_m, self.reach_m)
        # A moving pad's print moves over the ground: not evidence of anything (grown a little: the
        # estimate lags the print's edges).
        own = zone_polygon(pad[0], pad[1], self.pad_size_m, MOVING_PAD_EXCLUSION_M) if self.pad_moves else None
        look = self.check.look(image, stamp, pose, ground, zone, own, self.pad_velocity() if own is not None else None)
        inside = zone_polygon(pad[0], pad[1], self.pad_size_m, self.reach_m - ZONE_EDGE_M)

        def in_view(ne):
            return bool(LandingZoneCheck.inside(np.asarray(ne, float).reshape(1, 2), inside)[0])

        tracks = self.monitor.add_zone(stamp, [f.footprint for f in look.findings], look.heights_judged, in_view)
        if self.recorder is not None:
            self.recorder.zone(stamp, look.why if not look.judged else ("heights" if look.heights_judged else "motion"),
                               look.corners, round(look.baseline_m, 3), [(f.kind, None if f.height_m is None else round(f.height_m, 2), f.corners,
                                        [round(float(v), 2) for v in f.footprint.centre_ne]) for f in look.findings],
                               [(t.id, self.monitor.track_name(t), [round(float(v), 2) for v in t.position_ne],
                                 [round(float(v), 2) for v in t.velocity_ne]) for t in tracks])
