"""Mission, vehicle and camera configuration: YAML files validated on load.

A mission file names the pad (where it is, what it looks like), how to approach it, the
limits and timeouts of every landing phase and the fallback; it points at a vehicle file
(camera mount, speed limits) and a camera file (calibration). Paths inside a file are
relative to that file. Any error names the file, the field and the bad value.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from . import assets
from .errors import ConfigError
from .files import MAX_CONFIG_BYTES, checked_file, read_text

PositiveFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]
SAFE_NAME_MAX = 64


def _safe_name(name: str) -> str:
    # Names become folder and file names (flight records): nothing that climbs out of the folder,
    # hides, or is too long for a file system.
    ok = 0 < len(name) <= SAFE_NAME_MAX and name[0].isalnum() and all(c.isalnum() or c in "._-" for c in name)
    if not ok or not name.isascii():
        raise ValueError(f"must be a plain name: ASCII letters, digits, '.', '_' or '-', starting with a letter or "
                         f"digit, at most {SAFE_NAME_MAX} characters (it names files and folders)")
    return name


SafeName = Annotated[str, AfterValidator(_safe_name)]


class FieldRuleError(ValueError):
    """A rule across fields, broken: names the field (below the model that checks it) and its value."""

    def __init__(self, field: str, value, problem: str):
        super().__init__(problem)
        self.field, self.value, self.problem = field, value, problem


class Strict(BaseModel):
    # Unknown keys are typos until proven otherwise.
    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)


# --------------------------------------------------------------------------- camera


class CameraConfig(Strict):
    """Intrinsics and distortion of one camera, as written by `companion calibrate`."""

    model: Literal["pinhole"] = "pinhole"
    """Projection model (OpenCV pinhole with distortion)."""
    image_size: tuple[Annotated[int, Field(gt=0)], Annotated[int, Field(gt=0)]]
    """Width and height of the frames, pixels."""
    camera_matrix: tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
    """Intrinsics [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], pixels."""
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    """OpenCV order: k1, k2, p1, p2[, k3[, k4, k5, k6]]"""
    rms_reprojection_error_px: NonNegFloat | None = None
    """RMS reprojection error of the calibration that made this file."""

    @field_validator("camera_matrix")
    @classmethod
    def _check_matrix(cls, k):
        if k[0][0] <= 0 or k[1][1] <= 0:
            raise ValueError("focal lengths fx and fy must be > 0")
        if k[1][0] != 0 or k[2][0] != 0 or k[2][1] != 0 or k[2][2] != 1:
            raise ValueError("must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
        return k

    @field_validator("distortion")
    @classmethod
    def _check_distortion(cls, d):
        if len(d) not in (4, 5, 8):
            raise ValueError("needs 4, 5 or 8 coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6]])")
        return d

    @model_validator(mode="after")
    def _check_principal_point(self):
        (w, h), k = self.image_size, self.camera_matrix
        if not (0 < k[0][2] < w and 0 < k[1][2] < h):
            raise FieldRuleError("camera_matrix", [k[0][2], k[1][2]],
                                 f"principal point (cx, cy) must lie inside the {w}x{h} image")
        return self


# --------------------------------------------------------------------------- vehicle


class CameraMount(Strict):
    offset_frd_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Camera optical centre relative to the vehicle reference point, body FRD, metres."""
    yaw_deg: float = 0.0
    """Rotation of the camera about the down axis relative to "image top = vehicle nose"."""


class VehicleConfig(Strict):
    name: str = "multicopter"
    """Name of the airframe, for the records."""
    camera_mount: CameraMount = CameraMount()
    """Where the downward camera sits and how it is turned."""
    max_horizontal_speed_m_s: PositiveFloat = 5.0
    """Horizontal speed never commanded above."""
    max_climb_speed_m_s: PositiveFloat = 2.0
    """Climb speed never commanded above."""
    max_descent_speed_m_s: PositiveFloat = 2.0
    """Descent speed never commanded above."""
    max_yaw_rate_deg_s: PositiveFloat = 45.0
    """Yaw rate never commanded above."""
    velocity_response_s: PositiveFloat = 0.4
    """Time constant of the autopilot's horizontal velocity loop, setpoint to velocity (s): the
    gust rejection's model of it. About 1 / MPC_XY_VEL_P_ACC on PX4; 0.2-0.6 s all work."""


# --------------------------------------------------------------------------- mission


class ArucoMarker(Strict):
    id: Annotated[int, Field(ge=0)]
    """Marker id in the pad's dictionary."""
    x_m: float
    """Marker centre on the pad: x toward the pad heading, y to its right, metres."""
    y_m: float
    """Marker centre, metres to the right of the pad centre (see x_m)."""
    size_m: PositiveFloat
    """Side of the marker's black square, metres."""


ARUCO_DICTIONARIES = (
    "DICT_4X4_50", "DICT_4X4_100", "DICT_4X4_250", "DICT_5X5_50", "DICT_5X5_100",
    "DICT_6X6_50", "DICT_6X6_250", "DICT_APRILTAG_36h11",
)
# Markers in each dictionary (ids 0 .. n-1); AprilTag 36h11 has 587.
ARUCO_DICTIONARY_SIZES = {name: int(name.rsplit("_", 1)[1]) for name in ARUCO_DICTIONARIES[:-1]}
ARUCO_DICTIONARY_SIZES["DICT_APRILTAG_36h11"] = 587


class ArucoPadConfig(Strict):
    dictionary: Literal[ARUCO_DICTIONARIES] = "DICT_4X4_50"  # type: ignore[valid-type]
    """OpenCV ArUco dictionary the markers come from."""
    size_m: PositiveFloat = 1.2
    """Side of the square pad, metres (the printed sheet)."""
    markers: tuple[ArucoMarker, ...] = ()
    """Empty: the default layout (four corner markers as in the safety-aware landing paper, plus a
    small centre marker that keeps the pad in view for the last metre)."""

    @model_validator(mode="after")
    def _check_markers(self):
        ids = [m.id for m in self.markers]
        if len(ids) != len(set(ids)):
            raise ValueError(f"marker ids must be unique, got {ids}")
        size = ARUCO_DICTIONARY_SIZES[self.dictionary]
        for i, m in enumerate(self.markers):
            if m.id >= size:
                raise FieldRuleError(f"markers.{i}.id", m.id, f"not an id of {self.dictionary} (0 to {size - 1})")
        for m in self.markers:
            half = self.size_m / 2
            if abs(m.x_m) + m.size_m / 2 > half + 1e-9 or abs(m.y_m) + m.size_m / 2 > half + 1e-9:
                raise ValueError(f"marker {m.id} does not fit on a {self.size_m} m pad")
        return self


class PatternPadConfig(Strict):
    size_m: PositiveFloat = 1.0
    """Side of the square pad, metres (the printed sheet); the pattern scales with it."""
    model: Path | None = None
    """ONNX pad detector (relative to the mission file); default: the shipped A-YOLOX model."""
    score_threshold: Annotated[float, Field(gt=0, lt=1)] = 0.3
    """Detections below this score are ignored."""
    acquisition_input_size: Annotated[int, Field(ge=128, le=1280, multiple_of=32)] = 640
    """Network input for whole-frame passes (finding the pad, and after losing it): larger finds it
    from higher up, at four times the cost of the tracking input when doubled."""
    tracking_window_px: Annotated[int, Field(ge=64, le=1280)] = 320
    """Smallest window cut around the pad once found, full-resolution pixels (larger when the pad's
    box needs it); resized into the tracking input."""
    tracking_input_size: Annotated[int, Field(ge=128, le=1280, multiple_of=32)] = 416
    """Network input for that window. The shipped model was trained on 320 px scenes enlarged to
    416: a 320 px window goes in 1.3x enlarged, which finds smaller patterns (a smaller input is
    cheaper and misses more of them)."""
    threads: Annotated[int, Field(ge=1, le=16)] = 2
    """onnxruntime intra-op threads."""


class PadConfig(Strict):
    type: Literal["aruco", "pattern"] = "aruco"
    """Pad type: aruco (the safety-aware landing paper's four-marker pad, plus a centre marker) or
    pattern (the A-YOLOX paper's nested square-and-circle pattern, found by the learned detector)."""
    latitude_deg: Annotated[float, Field(ge=-90, le=90)]
    """Surveyed pad centre, WGS84 latitude."""
    longitude_deg: Annotated[float, Field(ge=-180, le=180)]
    """Surveyed pad centre, WGS84 longitude."""
    heading_deg: Annotated[float, Field(ge=-360, le=360)] = 0.0
    """Heading of the pad's x axis, degrees from north; the vehicle lands facing it."""
    aruco: ArucoPadConfig = ArucoPadConfig()
    """The ArUco pad's layout (when type is aruco)."""
    pattern: PatternPadConfig = PatternPadConfig()
    """The pattern pad and its detector (when type is pattern)."""


class ApproachConfig(Strict):
    altitude_m: Annotated[float, Field(gt=2, le=120)] = 20.0
    """Height above home at which the vehicle flies to the pad and looks for it."""
    speed_m_s: PositiveFloat = 5.0
    """Horizontal speed of the flight to the pad's coordinates."""
    acceptance_radius_m: PositiveFloat = 1.0
    """Arrived when this close (horizontally) to the pad's coordinates."""
    timeout_s: PositiveFloat = 90.0
    """Fallback if the pad's coordinates are not reached in this time."""


class SearchConfig(Strict):
    leg_spacing_m: PositiveFloat = 6.0
    """Square spiral around the expected pad position."""
    max_radius_m: PositiveFloat = 24.0
    """The spiral stops growing at this distance from the expected position."""
    speed_m_s: PositiveFloat = 3.0
    """Horizontal speed along the spiral."""


class AcquisitionConfig(Strict):
    confirm_detections: Annotated[int, Field(ge=1)] = 5
    """Pad detections needed, after arriving, to believe the pad is there."""
    centre_radius_m: PositiveFloat = 1.5
    """Centred enough to start the yaw alignment: horizontal error, metres."""
    timeout_s: PositiveFloat = 60.0
    """Give up (fallback) if the pad is not found and centred in this time."""
    search: SearchConfig = SearchConfig()
    """The search pattern flown while the pad is not in view."""


class AlignmentConfig(Strict):
    tolerance_deg: PositiveFloat = 5.0
    """Heading error to the pad's heading within which the vehicle is aligned."""
    timeout_s: PositiveFloat = 20.0
    """Retry if not aligned within this time."""
    heading_search_min_height_m: PositiveFloat = 4.0
    """A pad whose heading shows only from closer (the pattern pad's small triangle) is descended
    to, centred, until its heading is seen, but not below this height above it."""
    heading_search_timeout_s: PositiveFloat = 60.0
    """Retry if that descent has not shown the heading within this time (timeout_s then counts from
    the moment the heading is known)."""


class PidConfig(Strict):
    kp: NonNegFloat = 1.5
    """Proportional gain, (m/s) per metre of horizontal error."""
    ki: NonNegFloat = 0.2
    """Integral gain, (m/s) per metre-second."""
    kd: NonNegFloat = 0.8
    """Derivative gain, (m/s) per (m/s): the damping of the centring against a slow velocity loop
    (PX4 v1.16 SIH: 63 % of a step in 0.9 s, where 0.05 let the vehicle swing 10-20 cm about the
    pad over the last metre)."""
    integral_limit: NonNegFloat = 0.6
    """m/s contribution"""


class GustRejectionConfig(Strict):
    enabled: bool = True
    """Command against the horizontal push that the autopilot's velocity loop has not yet taken out
    (a gust), estimated from the measured velocity and a model of that loop (vehicle
    velocity_response_s). Used while centering over the pad and in the touchdown."""
    filter_s: PositiveFloat = 0.15
    """Low-pass time constant of the push estimate: shorter follows gusts faster, longer passes less
    velocity noise."""
    max_correction_m_s: PositiveFloat = 1.0
    """The correction is never faster than this."""


class DescentConfig(Strict):
    pid: PidConfig = PidConfig()
    """Gains of the horizontal centering PID (the A-YOLOX paper's Eq. 4)."""
    gust_rejection: GustRejectionConfig = GustRejectionConfig()
    """Disturbance observer on the autopilot's velocity loop, for the centering and the touchdown."""
    speed_gain_per_s: PositiveFloat = 0.25
    """Descent speed = clamp(gain * height, min, max)."""
    min_speed_m_s: PositiveFloat = 0.25
    """Slowest descent (near the pad)."""
    max_speed_m_s: PositiveFloat = 1.5
    """Fastest descent (high up)."""
    cone_radius_at_pad_m: PositiveFloat = 0.04
    """Allowed horizontal error to keep descending: radius_at_pad + slope * height."""
    cone_slope: PositiveFloat = 0.08
    """Growth of the allowed horizontal error per metre of height."""
    max_horizontal_speed_m_s: PositiveFloat = 2.5
    """Horizontal speed limit = clamp(height * gain, min, max) near the pad."""
    target_lost_timeout_s: PositiveFloat = 1.5
    """Pad unseen this long during the descent: retry climb."""
    blind_below_height_m: PositiveFloat = 1.0
    """Below this height the pad may leave the view (camera offset, tilt). The pad does not move in the
    local frame, so there the last estimate stays usable for this long before the pad counts as lost."""
    blind_estimate_max_age_s: PositiveFloat = 3.0
    """How long the last estimate stays usable below blind_below_height_m."""
    max_estimate_age_s: PositiveFloat = 0.5
    """The estimate must have been updated this recently to descend at all."""
    timeout_s: PositiveFloat = 120.0
    """Retry if the descent has not reached the touchdown in this time."""

    @model_validator(mode="after")
    def _check_speeds(self):
        if self.min_speed_m_s > self.max_speed_m_s:
            raise FieldRuleError("min_speed_m_s", self.min_speed_m_s,
                                 f"must not exceed max_speed_m_s ({self.max_speed_m_s})")
        return self


class TouchdownConfig(Strict):
    commit_height_m: PositiveFloat = 0.5
    """Below this height above the pad the vehicle commits: final descent without vision."""
    speed_m_s: PositiveFloat = 0.8
    """Descent speed of the final part."""
    timeout_s: PositiveFloat = 15.0
    """Fallback if the autopilot has not reported landed in this time."""


class RetryConfig(Strict):
    max_retries: Annotated[int, Field(ge=0, le=10)] = 2
    """Retry climbs allowed before the fallback."""
    climb_to_height_m: PositiveFloat = 8.0
    """Height above the pad to climb to before looking again."""
    timeout_s: PositiveFloat = 30.0
    """Fallback if the climb takes longer than this."""


# COCO names of the things a vehicle must not land on (the shipped model's label set).
DEFAULT_OBSTACLE_CLASSES = ("person", "bicycle", "car", "motorcycle", "bus", "truck", "dog", "cat", "horse",
                            "sheep", "cow", "backpack", "suitcase", "chair", "bench", "umbrella", "sports ball")


# VisDrone-DET's ten labels, as exported by detectors trained on it, renamed to the safety classes.
VISDRONE_LABEL_MAP = {"pedestrian": "person", "people": "person", "bicycle": "bicycle", "car": "car", "van": "car",
                      "truck": "truck", "tricycle": "motorcycle", "awning-tricycle": "motorcycle", "bus": "bus",
                      "motor": "motorcycle"}
LABEL_MAPS = {"visdrone": VISDRONE_LABEL_MAP}


class TilingConfig(Strict):
    """Full-resolution inference for small objects: the frame cut into tiles of the network's input."""

    enabled: bool = False
    """Detect on overlapping tiles of `input_size` pixels cut from the full frame (native scale: a
    person 23 px wide stays 23 px), instead of on the whole frame shrunk to `input_size`. Costs
    one network pass per tile (15 for a 1280x720 frame at 320 px): lower `rate_hz` to match
    (`companion bench` prints the cost)."""
    overlap_px: Annotated[int, Field(ge=0, le=512)] = 48
    """Tiles overlap by at least this much, so that an object up to this size is whole in one tile."""
    whole_frame: bool = True
    """Also detect once on the whole frame letterboxed to `input_size`, for objects larger than a tile."""


class ObstacleDetectorConfig(Strict):
    source: Literal["model", "none", "ground_truth"] = "model"
    """model: an ONNX detector (the shipped NanoDet-m, COCO, unless `model` names another); none: no
    detector (occlusion and evidence checks still apply); ground_truth: the simulator's own detector
    (misses and false alarms per scenario), for `companion sim` only."""
    model: str | None = None
    """ONNX file and its label file (one class name per line), relative to the mission file."""
    labels: str | None = None
    """Label file of the model (one class name per line); default: the shipped COCO labels."""
    format: Literal["nanodet", "yolov8", "yolo11", "yolov5", "yolox"] = "nanodet"
    """Export layout: nanodet (the shipped model), yolov8 / yolo11 (ultralytics, [1, 4+C, N]), yolov5
    ([1, N, 5+C]), yolox ([1, N, 5+C], raw grid outputs)."""
    input_size: Annotated[int, Field(ge=64, le=1280, multiple_of=32)] = 320
    """Network input side, pixels (a multiple of 32 for a model with a free input size)."""
    label_map: Literal["visdrone"] | dict[str, str] = {}
    """The model's labels renamed before `classes` applies, e.g. {pedestrian: person, van: car}, or
    `visdrone` for a model trained on VisDrone-DET (pedestrian, people -> person; van -> car;
    motor, tricycle, awning-tricycle -> motorcycle; bicycle, car, truck, bus kept). Labels not
    named keep their own name. The names appear in the safety hold's STATUSTEXT."""
    classes: tuple[str, ...] = DEFAULT_OBSTACLE_CLASSES
    """Detected classes that count as obstacles (names from the label file, after `label_map`)."""
    print_lookalikes: tuple[str, ...] = ("sports ball",)
    """Classes the pad's own print is taken for (COCO models see the pattern pad's rings as balls):
    such a detection whose box is a printed feature the pad detector found in view (an ArUco
    marker, a small pattern, the outer ring) is the print, not an obstacle. An object lying on a
    feature hides it from the pad detector, so it still counts."""
    score_threshold: Annotated[float, Field(gt=0, lt=1)] = 0.35
    """Detections scoring below this are ignored."""
    rate_hz: Annotated[float, Field(gt=0, le=60)] = 15.0
    """Frames per second given to the detector (it runs beside the pad detector, on the newest frame)."""
    threads: Annotated[int, Field(ge=1, le=16)] = 2
    """onnxruntime intra-op threads (capped at the cores this process may use)."""
    tiles: TilingConfig = TilingConfig()
    """Tiled, full-resolution inference (off by default)."""

    def label_mapping(self) -> dict[str, str]:
        return dict(LABEL_MAPS[self.label_map]) if isinstance(self.label_map, str) else dict(self.label_map)



class TrafficConfig(Strict):
    """Air traffic (ADSB_VEHICLE, e.g. from a ground observer node) as an obstacle for the safety hold."""

    enabled: bool = False
    """Listen for ADSB_VEHICLE reports and hold the descent while another aircraft is near the pad."""
    url: str | None = None
    """pymavlink URL to hear the reports on (e.g. udpin:0.0.0.0:14590, where the ground node or
    mavlink-router sends them); default: beside a udpout:// MAVSDK URL (the traffic the autopilot streams: its ADS-B receiver's, or forwarded). Not
    MAVSDK's own connection: it passes on only the autopilot's messages."""
    radius_m: PositiveFloat = 10.0
    """An aircraft inside this horizontal distance of the pad centre ..."""
    ceiling_m: PositiveFloat = 40.0
    """... and below this height above the pad is inside the pad's cylinder."""
    max_age_s: PositiveFloat = 3.0
    """A report older than this no longer counts (the aircraft's track aged out at its source)."""
    own_ship_gate_m: PositiveFloat = 4.0
    """The one report within this distance of our own position is ourselves (a ground node sees the
    landing vehicle too); its ICAO address is then ignored for as long as it stays near us."""
    own_icao: Annotated[int, Field(ge=0, le=0xFFFFFF)] | None = None
    """Our own ICAO address, where the vehicle carries a transponder."""


class LandingZoneConfig(Strict):
    """The class-agnostic landing-zone check: what stands above the ground or moves on it near the pad,
    from the parallax and motion of tracked corners between frames (no model, no classes)."""

    enabled: bool = True
    """Run the check (it does not depend on the obstacle detector, and holds the descent on its own;
    the safety hold sways only with it on). Off: only the detector's classes and the pad's print are
    judged."""
    rate_hz: Annotated[float, Field(gt=0, le=30)] = 10.0
    """Frames per second it judges (on the newest frame)."""
    watch_m: NonNegFloat = 2.5
    """How far beyond the margin it looks, so that something heading for the pad is tracked before
    it arrives."""
    min_height_m: PositiveFloat = 0.3
    """A static point at least this high above the ground (and several sigma of the tracking noise)
    counts as standing structure."""
    min_corners: Annotated[int, Field(ge=2)] = 4
    """Tracked corners that make one finding (fewer are noise)."""
    max_features: Annotated[int, Field(ge=50, le=2000)] = 250
    """Corners tracked per frame, over the whole view (the ground fit needs the ground around the zone too)."""
    working_width_px: Annotated[int, Field(ge=160, le=4096)] = 640
    """The frame is scaled down to this width for tracking."""
    min_pair_age_s: PositiveFloat = 0.05
    """Motion is judged against the newest frame at least this old ..."""
    max_pair_age_s: PositiveFloat = 1.0
    """... and heights against the frame with the most camera travel up to this old (less travel
    than keeps a tall thing's parallax trackable)."""
    min_baseline_m: PositiveFloat = 0.05
    """Camera travel between the two frames below which a pair is not judged."""


class SafetyConfig(Strict):
    enabled: bool = True
    """Check the pad for obstacles and occlusion at all (off: the pad is assumed clear)."""
    margin_m: NonNegFloat = 0.5
    """Obstacles count when their ground footprint comes within this distance of the pad's edge."""
    safe_height_m: PositiveFloat = 5.0
    """The safety hold climbs to this height above the pad if below it."""
    clear_for_s: PositiveFloat = 3.0
    """The pad must have been clear this long before a hold resumes the descent."""
    hold_timeout_s: PositiveFloat = 60.0
    """A hold lasting this long aborts the landing (to abort_to)."""
    hold_sway_m: NonNegFloat = 0.3
    """While holding, the vehicle sways this far either side of the pad (across its heading), so that
    the landing-zone check keeps measuring heights by parallax (0: hover still)."""
    hold_sway_period_s: PositiveFloat = 4.0
    """One sway, there and back."""
    prediction_horizon_s: NonNegFloat = 2.0
    """A tracked obstacle whose predicted path enters the margin within this horizon holds the descent
    before it arrives."""
    confirm_detections: Annotated[int, Field(ge=1)] = 4
    """Detections that make a confirmed obstacle track, and how long an obstacle last seen in view is
    remembered (one that left the view is kept until its place is seen again)."""
    track_lost_after_s: PositiveFloat = 1.0
    """A track whose place is in view but that is not detected for this long is dropped."""
    track_memory_s: PositiveFloat = 30.0
    """A track whose place is out of view is remembered this long."""
    occlusion_fraction: Annotated[float, Field(gt=0, lt=1)] = 0.04
    """Occlusion: the pad counts as occupied when this fraction of its visible surface cells differs
    from the printed pad, in looks spanning occlusion_confirm_s."""
    occlusion_confirm_s: NonNegFloat = 0.3
    """The covered fraction must persist this long to count."""
    evidence_max_age_s: PositiveFloat = 0.5
    """No evidence is not clearance: below safe_height_m and above last_look_height_m, the pad area must
    have been seen (pad found, frame usable, detector run) this recently to keep descending, and after
    no_evidence_hold_s without a look the vehicle goes into the hold."""
    no_evidence_hold_s: PositiveFloat = 1.5
    """Without a usable look for this long (below safe_height_m), the vehicle holds."""
    last_look_height_m: PositiveFloat = 1.5
    """Below this height no fresh evidence is required (the pad fills the view or leaves it)."""
    abort_to: Literal["fallback", "hold", "rtl"] = "fallback"
    """Where a hold that times out hands the vehicle: the mission's fallback, or another mode. A
    fallback of `land` would come down on the very thing that blocked the pad, so the abort holds
    instead (and says so)."""
    obstacles: ObstacleDetectorConfig = ObstacleDetectorConfig()
    """The obstacle detector."""
    traffic: TrafficConfig = TrafficConfig()
    """Aircraft near the pad (ADSB_VEHICLE reports), from a ground observer node or a transponder receiver."""
    zone: LandingZoneConfig = LandingZoneConfig()
    """The class-agnostic landing-zone check."""

    @model_validator(mode="after")
    def _check_heights(self):
        if self.last_look_height_m >= self.safe_height_m:
            raise ValueError(f"last_look_height_m ({self.last_look_height_m}) must be below safe_height_m "
                             f"({self.safe_height_m})")
        return self


class EstimationConfig(Strict):
    latency_compensation: bool = True
    """Apply each vision measurement with the vehicle's pose at the frame's capture time (as PX4's
    vision target estimator and ArduPilot's PLND_LAG do). Off only for comparison."""
    camera_latency_s: Annotated[float, Field(ge=0, le=1.0)] = 0.0
    """For cameras that give no capture time (OpenCV VideoCapture): exposure-to-arrival delay."""
    pad_motion: Literal["fixed", "moving"] = "fixed"
    """fixed: the pad stands still; the estimator gives it only the apparent motion of the
    autopilot's velocity error (below), which fades within seconds, so a glitch close up cannot
    become a drift that lasts. moving: a pad on a vehicle or a boat; the estimator tracks its own
    velocity and the controller follows it (PX4's LTEST_MODE makes the same choice)."""
    target_acceleration_m_s2: NonNegFloat = 0.15
    """How fast a moving pad's velocity may change, m/s^2, 1-sigma (pad_motion: moving)."""
    autopilot_velocity_error_m_s: tuple[NonNegFloat, NonNegFloat] = (0.2, 0.19)
    """How far off the autopilot's velocity estimate may be, 1-sigma (horizontal per axis, down).
    Its velocity loop holds that wrong velocity, so the vehicle drifts by it and even a fixed pad
    seems to move: the estimator tracks that motion and carries it on while the pad is out of
    view. PX4 v1.16 EKF2 on SIH's GPS: 0.13-0.32 and 0.19 m/s. (0, 0): an autopilot whose velocity
    is right (a fixed pad then has no velocity)."""
    autopilot_velocity_error_time_s: tuple[PositiveFloat, PositiveFloat] = (5.0, 6.0)
    """How long that error lasts (correlation time, horizontal and down). PX4 SIH: 0.07-0.10 m/s of
    change within 0.5 s fits 5 s horizontally; 5-7 s down."""
    camera_tilt_from_pad: bool = True
    """Measure the camera's tilt against the level pad (a full pad pose from the image: the ArUco
    pad) and correct the autopilot's attitude by it for every frame. PX4 v1.16 EKF2 on SIH was
    20-60 mrad off in roll and pitch, which moves the pad's measured position by 2-6 cm per metre
    of height; a camera mount's misalignment does the same. Off for a pad that does not lie level
    (a ramp, a boat's deck)."""
    height_source: Literal["auto", "pnp", "similar_triangles", "rangefinder"] = "auto"
    """Height above the pad: best available source, or one forced."""
    pad_following_below_m: NonNegFloat = 1.0
    """Where the detector loses the pad this low (the camera's height over it, m), its pose is
    carried on by the image motion of the print (the last half metre, where the camera, ahead of
    the vehicle's centre, no longer sees a marker whole). 0: off (the last half metre is flown on
    the autopilot's position alone)."""
    pad_following_max_s: PositiveFloat = 2.0
    """How long after the last detection the pad is followed so (s)."""


class LinkConfig(Strict):
    setpoint_rate_hz: Annotated[float, Field(ge=20, le=100)] = 50.0
    """Rate of the velocity setpoints sent in OFFBOARD (PX4 needs more than 2 Hz)."""
    heartbeat_rate_hz: Annotated[float, Field(ge=1, le=50)] = 10.0
    """Asked of the autopilot (HEARTBEAT, and CURRENT_MODE on PX4, which keeps HEARTBEAT at 1 Hz)
    so that a pilot's mode change is seen within ~0.1 s."""
    position_smoothing_s: NonNegFloat = 0.0
    """0: the landing's position is the autopilot's estimate as it comes. Above 0: it integrates
    the autopilot's velocity, pulled toward its position with this time constant. Not for PX4:
    its velocity is 0.1-0.3 m/s off for seconds (SIH), so the integral leaves the truth by
    0.26-0.36 m within a second where its position moves 11 cm; only for an autopilot whose
    velocity is better than its position."""
    connect_timeout_s: PositiveFloat = 15.0
    """Give up if the autopilot is not heard within this time."""
    lost_timeout_s: PositiveFloat = 10.0
    """A link silent this long during a landing ends it: the vehicle is handed to the fallback (the
    autopilot's own offboard-loss failsafe has acted meanwhile)."""
    after_outage: Literal["resume", "fallback"] = "resume"
    """When the link comes back and the autopilot has switched to its offboard-loss failsafe (HOLD):
    resume the landing, or hand the vehicle to the mission's fallback. Only a failsafe the autopilot
    reports (HEARTBEAT system_status CRITICAL, or its failsafe STATUSTEXT) is resumed after; a mode
    without that is the pilot's, and always wins."""


class TriggerConfig(Strict):
    when: Literal["now", "rtl", "command"] = "now"
    """now: land at once. rtl: wait until the autopilot is returning (RTL) and within within_m of the
    pad, then take over (the daemon is started before the flight). command: wait for the ground
    station's COMMAND_LONG `command` addressed to the companion, ACK it, then land. (Not `on`:
    YAML 1.1 reads an unquoted `on` key as true.)"""
    command: Annotated[int, Field(ge=0, le=65535)] = 31010
    """The MAV_CMD that starts the landing with when: command (default MAV_CMD_USER_1)."""
    command_url: str | None = None
    """pymavlink URL on which ground-station commands reach the companion; default: beside a
    udpout:// MAVSDK URL (the autopilot routes them; MAVSDK's own connection passes on only the autopilot's messages)."""
    within_m: PositiveFloat = 60.0
    """With when: rtl, take over once the vehicle is this close (horizontally) to the pad."""


class LandingTargetConfig(Strict):
    """With control: landing_target, the autopilot's own precision landing flies the landing."""

    dialect: Literal["px4", "ardupilot"] = "px4"
    """px4: LANDING_TARGET in MAV_FRAME_LOCAL_NED, flown by PX4's precland (AUTO.PRECLAND);
    ardupilot: MAV_FRAME_BODY_FRD with distance and angles, flown by LAND with PLND_TYPE = 1."""
    rate_hz: Annotated[float, Field(ge=10, le=50)] = 20.0
    """LANDING_TARGET rate (the MAVLink landing-target service asks for 10 to 50 Hz)."""
    url: str | None = None
    """pymavlink URL of a second connection to the autopilot for LANDING_TARGET (e.g.
    udpout:192.168.1.10:14541 through mavlink-router); default: MAVSDK's own connection (PX4 answers only the first client on each UDP port)."""


class Mission(Strict):
    name: SafeName
    """Name of the mission, used in flight-record folder names."""
    vehicle: str = "../config/vehicle_quad.yaml"
    """Vehicle file (camera mount, speed limits), relative to this file."""
    camera: str = "../config/camera_sim.yaml"
    """Camera calibration file (as written by `companion calibrate`), relative to this file."""
    pad: PadConfig
    """Where the pad is and what it looks like."""
    trigger: TriggerConfig = TriggerConfig()
    """When the landing starts."""
    approach: ApproachConfig = ApproachConfig()
    """The flight to the pad's coordinates."""
    acquisition: AcquisitionConfig = AcquisitionConfig()
    """Finding the pad on arrival."""
    alignment: AlignmentConfig = AlignmentConfig()
    """Turning to the pad's heading before the descent."""
    descent: DescentConfig = DescentConfig()
    """Centering and descending over the pad."""
    touchdown: TouchdownConfig = TouchdownConfig()
    """The final, committed part of the descent."""
    retry: RetryConfig = RetryConfig()
    """Climbing back and looking again when the pad is lost."""
    safety: SafetyConfig = SafetyConfig()
    """Obstacles, occlusion and evidence: when the landing must not go on."""
    control: Literal["offboard", "landing_target"] = "offboard"
    """offboard: the companion flies the landing with velocity setpoints; landing_target: it streams
    LANDING_TARGET and the autopilot's precision landing flies (from above the pad)."""
    landing_target: LandingTargetConfig = LandingTargetConfig()
    """The LANDING_TARGET stream (control: landing_target)."""
    fallback: Literal["land", "hold", "rtl"] = "land"
    """What the autopilot is handed on a timeout, spent retries or an internal failure: land, hold or rtl."""
    estimation: EstimationConfig = EstimationConfig()
    """How measurements become the pad estimate."""
    link: LinkConfig = LinkConfig()
    """The MAVLink connection's rates and timeouts."""

    @model_validator(mode="after")
    def _check_heights(self):
        # The committed final descent is blind: it must start below the height the pad is looked for from.
        commit, approach = self.touchdown.commit_height_m, self.approach.altitude_m
        if commit >= approach:
            raise FieldRuleError("touchdown.commit_height_m", commit, f"must be below approach.altitude_m ({approach})")
        return self


class LoadedMission(BaseModel):
    """A mission with the vehicle and camera files it names, all validated."""

    model_config = ConfigDict(frozen=True, arbitrary_types_allowed=True)
    path: Path
    mission: Mission
    vehicle: VehicleConfig
    camera: CameraConfig


# --------------------------------------------------------------------------- loading


class StrictYamlLoader(yaml.SafeLoader):
    """PyYAML's SafeLoader, less what no configuration needs and a slip or an attack can use:
    aliases (an alias bomb expands without end; a merged block hides where a value came from)
    and deep nesting (PyYAML recurses per level)."""

    MAX_DEPTH = 40

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            raise yaml.composer.ComposerError(None, None, "aliases (*name) are not allowed in a configuration",
                                              self.peek_event().start_mark)
        self._depth = getattr(self, "_depth", 0) + 1
        try:
            if self._depth > self.MAX_DEPTH:
                raise yaml.composer.ComposerError(None, None, f"nested deeper than {self.MAX_DEPTH} levels",
                                                  self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


class _DuplicateKey(Exception):
    def __init__(self, field: str, first_line: int, line: int):
        self.field, self.first_line, self.line = field, first_line, line


def _refuse_duplicate_keys(node, where: str = "") -> None:
    """A key given twice: YAML keeps the last silently (a second `pad:` block moved the pad)."""
    if isinstance(node, yaml.MappingNode):
        seen: dict[str, int] = {}
        for key, value in node.value:
            name = key.value if isinstance(key, yaml.ScalarNode) else None
            if name is not None and name in seen:
                raise _DuplicateKey(f"{where}{name}", seen[name], key.start_mark.line + 1)
            if name is not None:
                seen[name] = key.start_mark.line + 1
            _refuse_duplicate_keys(value, f"{where}{name}.")
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _refuse_duplicate_keys(item, f"{where}{i}.")


def parse_yaml(text: str, path, field: str | None = None):
    """YAML text (a file's, or one `--set` value) to data, refusing aliases, duplicate keys and
    deep nesting; errors name path (and field, for a value)."""
    loader = StrictYamlLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _refuse_duplicate_keys(node)
        return loader.construct_document(node)
    except _DuplicateKey as dup:
        raise ConfigError(path, f"{field}.{dup.field}" if field else dup.field,
                          problem=f"given twice (lines {dup.first_line} and {dup.line}); YAML would silently keep "
                                  "the second", has_value=False) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark and field is None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(path, field, text if field else None, f"not valid YAML: {where}{problem}") from None
    finally:
        loader.dispose()


def read_yaml_file(path: Path) -> dict[str, Any]:
    """A configuration file's top-level mapping, through the one gate every file passes."""
    path = Path(path)
    text = read_text(path, MAX_CONFIG_BYTES, lambda problem: ConfigError(path, None, problem=problem))
    data = parse_yaml(text, path)
    if not isinstance(data, dict):
        raise ConfigError(path, None, problem=f"expected a mapping at the top, found {type(data).__name__}")
    check_values(path, data)
    return data


def check_values(path, node, where: str = "", blame: dict[str, Any] | None = None) -> None:
    """Refuse what YAML reads but no field may hold: keys that YAML 1.1 turns into booleans, and
    non-finite numbers (.inf, .nan, 1e999)."""
    if isinstance(node, dict):
        for key, value in node.items():
            if isinstance(key, bool):
                field = f"{where}{key}"
                raise ConfigError(_blamed(path, field, blame), field, problem="a key that YAML reads as true/false (an "
                                  "unquoted on, off, yes or no); quote it, or use the documented name", has_value=False)
            check_values(path, value, f"{where}{key}.", blame)
    elif isinstance(node, list):
        for i, item in enumerate(node):
            check_values(path, item, f"{where}{i}.", blame)
    elif isinstance(node, float) and not math.isfinite(node):
        field = where.rstrip(".")
        raise ConfigError(_blamed(path, field, blame), field, node, "not a finite number")


def _blamed(path, field: str | None, blame: dict[str, Any] | None):
    """The file (or `--set`) that gave field: the override that set it or a section above it."""
    for key, source in (blame or {}).items():
        if field is not None and (field == key or field.startswith(key + ".")):
            return source
    return path


def _first_error(path: Path, exc: ValidationError, blame: dict[str, Any] | None = None) -> ConfigError:
    err = exc.errors(include_url=False)[0]
    field = ".".join(str(p) for p in err["loc"]) or None
    path = _blamed(path, field, blame)
    kind = err["type"]
    if kind == "missing":
        return ConfigError(path, field, problem="required field is missing", has_value=False)
    if kind == "extra_forbidden":
        return ConfigError(path, field, err.get("input"), "not a known field (misspelt?)")
    rule = (err.get("ctx") or {}).get("error")
    if isinstance(rule, FieldRuleError):
        field = ".".join([*map(str, err["loc"]), rule.field])
        return ConfigError(_blamed(path, field, blame), field, rule.value, rule.problem)
    msg = err["msg"].removeprefix("Value error, ")
    return ConfigError(path, field, err.get("input"), msg)


def parse_model(model: type[BaseModel], data: dict[str, Any], path: Path, blame: dict[str, Any] | None = None):
    """blame: dotted field -> the source that set it (an override), for the error message."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise _first_error(path, exc, blame) from None


def _referenced(mission_path: Path, field: str, value: str) -> Path:
    target = (mission_path.parent / value).resolve()
    if not target.exists():
        raise ConfigError(mission_path, field, value, f"no such file ({target})")
    return checked_file(target, MAX_CONFIG_BYTES, lambda problem: ConfigError(mission_path, field, value, f"{problem} ({target})"))


def load_camera(path: str | Path) -> CameraConfig:
    path = Path(path)
    return parse_model(CameraConfig, read_yaml_file(path), path)


def load_vehicle(path: str | Path) -> VehicleConfig:
    path = Path(path)
    return parse_model(VehicleConfig, read_yaml_file(path), path)


def apply_overrides(data: dict[str, Any], overrides: list[str], path, blame: dict[str, Any] | None = None
                    ) -> dict[str, Any]:
    """Apply `section.field=value` settings (value in YAML syntax) on top of a file's data. path:
    where the settings come from (a scenario file, or `--set`); blame records it per field."""
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key or any(not part for part in key.split(".")):
            raise ConfigError(path, None, problem=f"override {item!r} is not of the form section.field=value")
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(path, key, text, "cannot set a field inside a non-mapping value")
        value = parse_yaml(text, path, key)
        check_values(path, value, f"{key}.")
        node[parts[-1]] = value
        if blame is not None:
            blame[key] = path
    return data


def load_mission(path: str | Path, overrides: list[str] | tuple[str, ...] = (), *, override_source=None,
                 scenario: tuple[Path, tuple[str, ...]] | None = None) -> LoadedMission:
    """overrides: `section.field=value` settings, blamed on override_source (default: the mission
    file) in errors; scenario: (scenario file, its mission_overrides), applied first.
    A relative path that does not exist here may name a shipped mission (`missions/demo.yaml`)."""
    path = assets.locate(path)
    data, blame = read_yaml_file(path), {}
    if scenario is not None:
        apply_overrides(data, list(scenario[1]), scenario[0], blame)
    apply_overrides(data, list(overrides), override_source or path, blame)
    mission = parse_model(Mission, data, path, blame)
    vehicle = load_vehicle(_referenced(path, "vehicle", mission.vehicle))
    camera = load_camera(_referenced(path, "camera", mission.camera))
    return LoadedMission(path=path, mission=mission, vehicle=vehicle, camera=camera)


# --------------------------------------------------------------------------- ground observer node


class SurveyedPosition(Strict):
    latitude_deg: Annotated[float, Field(ge=-90, le=90)]
    """Where the node's camera is, surveyed (WGS84)."""
    longitude_deg: Annotated[float, Field(ge=-180, le=180)]
    """(WGS84)"""
    altitude_amsl_m: float
    """Height of the camera's optical centre above mean sea level, metres."""


class CameraPointing(Strict):
    """Which way the node's camera looks (the calibration gives the rest)."""

    elevation_deg: Annotated[float, Field(ge=10, le=90)] = 90.0
    """Angle of the optical axis above the horizon (90: straight up)."""
    azimuth_deg: Annotated[float, Field(ge=-360, le=360)] = 0.0
    """Compass direction the camera leans towards, and the one the image's bottom edge faces (with the
    camera straight up: the direction of the image's bottom edge)."""
    roll_deg: Annotated[float, Field(ge=-180, le=180)] = 0.0
    """Rotation of the image about the optical axis, clockwise as seen from behind the camera."""


class DroneDetectorConfig(Strict):
    model: str = "../models/drone/drone-ghost.onnx"
    """ONNX model (path relative to this file): the project's drone detector or your own export."""
    format: Literal["yolox", "yolov8", "yolo11", "yolov5"] = "yolox"
    """Output layout of the model (yolov8 / yolo11: ultralytics [1, 4 + classes, N])."""
    labels: tuple[str, ...] = ("drone",)
    """The model's class names, in its order."""
    classes: tuple[str, ...] = ("drone",)
    """Which of them are aircraft to track."""
    input_size: Annotated[int, Field(ge=64, le=2048, multiple_of=32)] = 800
    """Network input (the whole frame is letterboxed to it). 800: the shipped model's operating point,
    measured on real 640x480 frames (AP50 88.6 % at 640, 92.2 % at 800, 90.4 % at 960, 91.4 % at
    1280, at 11, 25, 30 and 55 ms per frame on 2 cores); larger finds smaller drones on a larger
    frame, at about the square of the cost."""
    score_threshold: Annotated[float, Field(gt=0, lt=1)] = 0.5
    """Detections below this score are dropped. 0.5: the shipped model's operating point on real
    frames at the 800 input (precision 93 %, recall 94 %, 0.013 false alarms per drone-free frame;
    at 0.4 ten times the false alarms for the same recall)."""
    threads: Annotated[int, Field(ge=1, le=16)] = 2
    """onnxruntime intra-op threads (capped at the cores this process may use)."""
    rate_hz: Annotated[float, Field(gt=0, le=60)] = 10.0
    """Frames per second given to the detector (newer frames are taken, older ones dropped)."""


class AirTrackingConfig(Strict):
    confirm_detections: Annotated[int, Field(ge=1)] = 3
    """Measurements that make a confirmed track (only confirmed tracks are published)."""
    lost_after_s: PositiveFloat = 2.0
    """A track not measured for this long is dropped (and no longer published)."""
    max_speed_m_s: PositiveFloat = 30.0
    """Process noise scale: the fastest manoeuvre the filter follows."""
    range_sigma: Annotated[float, Field(gt=0, lt=1)] = 0.06
    """Relative range error of one measurement (1 sigma), from the width measurement's pixel error."""


class AdsbOutputConfig(Strict):
    urls: tuple[str, ...] = ("udpout:127.0.0.1:14550",)
    """pymavlink URLs the ADSB_VEHICLE reports go to (a ground station, the landing companion, a router)."""
    system_id: Annotated[int, Field(ge=1, le=255)] = 42
    """MAVLink system id of the node (not the vehicle's)."""
    component_id: Annotated[int, Field(ge=1, le=255)] = 156
    """MAVLink component id (156: MAV_COMP_ID_ADSB)."""
    rate_hz: Annotated[float, Field(gt=0, le=20)] = 2.0
    """Reports per second per confirmed track."""
    icao_base: Annotated[int, Field(ge=0, le=0xFFFFFF)] = 0xF10000
    """Synthetic ICAO addresses: base + track number (wrapping within 4096)."""
    callsign_prefix: Annotated[str, Field(min_length=1, max_length=4)] = "OBS"
    """Callsigns are this prefix and the track number, e.g. OBS0003."""


class ObserverConfig(Strict):
    """A ground observer node (`companion observe`): an upward camera that detects drones, tracks
    them, measures their height from their known width and reports them as ADSB_VEHICLE."""

    name: SafeName = "observer"
    """The node's name, for its log."""
    camera: str = "camera_ground.yaml"
    """Calibration file of the node's camera (relative to this file), as written by `companion calibrate`."""
    source: str = "0"
    """The camera: a device index, a video file or a stream URL (OpenCV VideoCapture)."""
    position: SurveyedPosition
    """Where the node's camera is."""
    pointing: CameraPointing = CameraPointing()
    """Which way it looks."""
    drone_width_m: PositiveFloat = 0.56
    """Rotor tip to rotor tip of the drones to measure (the known size behind the ranging)."""
    detector: DroneDetectorConfig = DroneDetectorConfig()
    """The drone detector."""
    tracking: AirTrackingConfig = AirTrackingConfig()
    """Tracks of the drones seen."""
    output: AdsbOutputConfig = AdsbOutputConfig()
    """Where the ADSB_VEHICLE reports go."""


class LoadedObserver(BaseModel):
    model_config = ConfigDict(frozen=True, arbitrary_types_allowed=True)
    path: Path
    observer: ObserverConfig
    camera: CameraConfig
    model_path: Path


def load_observer(path: str | Path, overrides: list[str] | tuple[str, ...] = (), need_model: bool = True) -> LoadedObserver:
    """need_model: False where another detector is supplied (the simulator's ground truth).
    A relative path that does not exist here may name a shipped file (`config/observer_sim.yaml`)."""
    path = assets.locate(path)
    blame: dict[str, Any] = {}
    cfg = parse_model(ObserverConfig, apply_overrides(read_yaml_file(path), list(overrides), "--set", blame), path, blame)
    camera = load_camera(_referenced(path, "camera", cfg.camera))
    model = _referenced(path, "detector.model", cfg.detector.model) if need_model else \
        (path.parent / cfg.detector.model).resolve()
    unknown = [c for c in cfg.detector.classes if c not in cfg.detector.labels]
    if unknown:
        raise ConfigError(path, "detector.classes", unknown[0], f"not one of the model's labels {list(cfg.detector.labels)}")
    return LoadedObserver(path=path, observer=cfg, camera=camera, model_path=model)
