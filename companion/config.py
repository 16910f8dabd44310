"""Mission, vehicle and camera configuration: YAML files validated on load.

A mission file names the pad (where it is, what it looks like), how to approach it, the
limits and timeouts of every landing phase and the fallback; it points at a vehicle file
(camera mount, speed limits) and a camera file (calibration). Paths inside a file are
relative to that file. Any error names the file, the field and the bad value.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from .errors import ConfigError

PositiveFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]


class Strict(BaseModel):
    # Unknown keys are typos until proven otherwise.
    model_config = ConfigDict(extra="forbid", frozen=True)


# --------------------------------------------------------------------------- camera


class CameraConfig(Strict):
    """Intrinsics and distortion of one camera, as written by `companion calibrate`."""

    model: Literal["pinhole"] = "pinhole"
    image_size: tuple[Annotated[int, Field(gt=0)], Annotated[int, Field(gt=0)]]
    camera_matrix: tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
    # OpenCV order: k1, k2, p1, p2[, k3[, k4, k5, k6]]
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    rms_reprojection_error_px: NonNegFloat | None = None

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


# --------------------------------------------------------------------------- vehicle


class CameraMount(Strict):
    # Camera optical centre relative to the vehicle reference point, body FRD, metres.
    offset_frd_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # Rotation of the camera about the down axis relative to "image top = vehicle nose".
    yaw_deg: float = 0.0


class VehicleConfig(Strict):
    name: str = "multicopter"
    camera_mount: CameraMount = CameraMount()
    max_horizontal_speed_m_s: PositiveFloat = 5.0
    max_climb_speed_m_s: PositiveFloat = 2.0
    max_descent_speed_m_s: PositiveFloat = 2.0
    max_yaw_rate_deg_s: PositiveFloat = 45.0


# --------------------------------------------------------------------------- mission


class ArucoMarker(Strict):
    id: Annotated[int, Field(ge=0)]
    # Marker centre on the pad: x toward the pad heading, y to its right, metres.
    x_m: float
    y_m: float
    size_m: PositiveFloat


ARUCO_DICTIONARIES = (
    "DICT_4X4_50", "DICT_4X4_100", "DICT_4X4_250", "DICT_5X5_50", "DICT_5X5_100",
    "DICT_6X6_50", "DICT_6X6_250", "DICT_APRILTAG_36h11",
)


class ArucoPadConfig(Strict):
    dictionary: Literal[ARUCO_DICTIONARIES] = "DICT_4X4_50"  # type: ignore[valid-type]
    size_m: PositiveFloat = 1.2
    # Empty: the default layout (four corner markers as in seed 001, plus a small centre
    # marker that keeps the pad in view for the last metre).
    markers: tuple[ArucoMarker, ...] = ()

    @model_validator(mode="after")
    def _check_markers(self):
        ids = [m.id for m in self.markers]
        if len(ids) != len(set(ids)):
            raise ValueError(f"marker ids must be unique, got {ids}")
        for m in self.markers:
            half = self.size_m / 2
            if abs(m.x_m) + m.size_m / 2 > half + 1e-9 or abs(m.y_m) + m.size_m / 2 > half + 1e-9:
                raise ValueError(f"marker {m.id} does not fit on a {self.size_m} m pad")
        return self


class PadConfig(Strict):
    type: Literal["aruco"] = "aruco"
    latitude_deg: Annotated[float, Field(ge=-90, le=90)]
    longitude_deg: Annotated[float, Field(ge=-180, le=180)]
    # Heading of the pad's x axis, degrees from north; the vehicle lands facing it.
    heading_deg: Annotated[float, Field(ge=-360, le=360)] = 0.0
    aruco: ArucoPadConfig = ArucoPadConfig()


class ApproachConfig(Strict):
    # Height above home at which the vehicle flies to the pad and looks for it.
    altitude_m: Annotated[float, Field(gt=2, le=120)] = 20.0
    speed_m_s: PositiveFloat = 5.0
    acceptance_radius_m: PositiveFloat = 1.0
    timeout_s: PositiveFloat = 90.0


class SearchConfig(Strict):
    # Square spiral around the expected pad position.
    leg_spacing_m: PositiveFloat = 6.0
    max_radius_m: PositiveFloat = 24.0
    speed_m_s: PositiveFloat = 3.0


class AcquisitionConfig(Strict):
    confirm_detections: Annotated[int, Field(ge=1)] = 5
    # Centred enough to start the yaw alignment: horizontal error, metres.
    centre_radius_m: PositiveFloat = 1.5
    timeout_s: PositiveFloat = 60.0
    search: SearchConfig = SearchConfig()


class AlignmentConfig(Strict):
    tolerance_deg: PositiveFloat = 5.0
    timeout_s: PositiveFloat = 20.0


class PidConfig(Strict):
    kp: NonNegFloat = 1.5
    ki: NonNegFloat = 0.2
    kd: NonNegFloat = 0.05
    integral_limit: NonNegFloat = 0.6  # m/s contribution


class DescentConfig(Strict):
    pid: PidConfig = PidConfig()
    # Descent speed = clamp(gain * height, min, max).
    speed_gain_per_s: PositiveFloat = 0.25
    min_speed_m_s: PositiveFloat = 0.25
    max_speed_m_s: PositiveFloat = 1.5
    # Allowed horizontal error to keep descending: radius_at_pad + slope * height.
    cone_radius_at_pad_m: PositiveFloat = 0.04
    cone_slope: PositiveFloat = 0.08
    # Horizontal speed limit = clamp(height * gain, min, max) near the pad.
    max_horizontal_speed_m_s: PositiveFloat = 2.5
    target_lost_timeout_s: PositiveFloat = 1.5
    # Below this height the pad may leave the view (camera offset, tilt). The pad does not move
    # in the local frame, so there the last estimate stays usable for this long before the
    # pad counts as lost.
    blind_below_height_m: PositiveFloat = 1.0
    blind_estimate_max_age_s: PositiveFloat = 3.0
    # The estimate must have been updated this recently to descend at all.
    max_estimate_age_s: PositiveFloat = 0.5
    timeout_s: PositiveFloat = 120.0


class TouchdownConfig(Strict):
    # Below this height above the pad the vehicle commits: final descent without vision.
    commit_height_m: PositiveFloat = 0.5
    speed_m_s: PositiveFloat = 0.8
    timeout_s: PositiveFloat = 15.0


class RetryConfig(Strict):
    max_retries: Annotated[int, Field(ge=0, le=10)] = 2
    climb_to_height_m: PositiveFloat = 8.0
    timeout_s: PositiveFloat = 30.0


# COCO names of the things a vehicle must not land on (the shipped model's label set).
DEFAULT_OBSTACLE_CLASSES = ("person", "bicycle", "car", "motorcycle", "bus", "truck", "dog", "cat", "horse",
                            "sheep", "cow", "backpack", "suitcase", "chair", "bench", "umbrella", "sports ball")


class ObstacleDetectorConfig(Strict):
    # model: an ONNX detector (the shipped NanoDet-m, COCO, unless `model` names another);
    # none: no detector (occlusion and evidence checks still apply); ground_truth: the
    # simulator's own detector (misses and false alarms per scenario), for `companion sim` only.
    source: Literal["model", "none", "ground_truth"] = "model"
    # ONNX file and its label file (one class name per line), relative to the mission file.
    model: str | None = None
    labels: str | None = None
    # Export layout: nanodet (the shipped model), yolov8 / yolo11 (ultralytics, [1, 4+C, N]),
    # yolov5 ([1, N, 5+C]), yolox ([1, N, 5+C], raw grid outputs).
    format: Literal["nanodet", "yolov8", "yolo11", "yolov5", "yolox"] = "nanodet"
    # Network input side, pixels (a multiple of 32 for a model with a free input size).
    input_size: Annotated[int, Field(ge=64, le=1280, multiple_of=32)] = 320
    classes: tuple[str, ...] = DEFAULT_OBSTACLE_CLASSES
    score_threshold: Annotated[float, Field(gt=0, lt=1)] = 0.35
    # Frames per second given to the detector (it runs beside the pad detector, on the newest frame).
    rate_hz: Annotated[float, Field(gt=0, le=60)] = 15.0
    threads: Annotated[int, Field(ge=1, le=16)] = 2


class SafetyConfig(Strict):
    enabled: bool = True
    # Obstacles count when their ground footprint comes within this distance of the pad's edge.
    margin_m: NonNegFloat = 0.5
    # The safety hold climbs to this height above the pad if below it.
    safe_height_m: PositiveFloat = 5.0
    clear_for_s: PositiveFloat = 3.0
    hold_timeout_s: PositiveFloat = 60.0
    # A tracked obstacle whose predicted path enters the margin within this horizon holds the
    # descent before it arrives.
    prediction_horizon_s: NonNegFloat = 2.0
    # Detections that make a confirmed obstacle track, and how long an obstacle last seen in
    # view is remembered (one that left the view is kept until its place is seen again).
    confirm_detections: Annotated[int, Field(ge=1)] = 3
    track_lost_after_s: PositiveFloat = 1.0
    track_memory_s: PositiveFloat = 30.0
    # Occlusion: the pad counts as occupied when this fraction of its visible surface cells
    # differs from the printed pad, in looks spanning occlusion_confirm_s.
    occlusion_fraction: Annotated[float, Field(gt=0, lt=1)] = 0.04
    occlusion_confirm_s: NonNegFloat = 0.3
    # No evidence is not clearance: below safe_height_m and above last_look_height_m, the pad
    # area must have been seen (pad found, frame usable, detector run) this recently to keep
    # descending, and after no_evidence_hold_s without a look the vehicle goes into the hold.
    evidence_max_age_s: PositiveFloat = 0.5
    no_evidence_hold_s: PositiveFloat = 1.5
    last_look_height_m: PositiveFloat = 1.5
    # Where a hold that times out hands the vehicle: the mission's fallback, or another mode.
    # A fallback of `land` would come down on the very thing that blocked the pad, so the
    # abort holds instead (and says so).
    abort_to: Literal["fallback", "hold", "rtl"] = "fallback"
    obstacles: ObstacleDetectorConfig = ObstacleDetectorConfig()

    @model_validator(mode="after")
    def _check_heights(self):
        if self.last_look_height_m >= self.safe_height_m:
            raise ValueError(f"last_look_height_m ({self.last_look_height_m}) must be below safe_height_m "
                             f"({self.safe_height_m})")
        return self


class EstimationConfig(Strict):
    # Apply each vision measurement with the vehicle's pose at the frame's capture time (as
    # PX4's vision target estimator and ArduPilot's PLND_LAG do). Off only for comparison.
    latency_compensation: bool = True
    # For cameras that give no capture time (OpenCV VideoCapture): exposure-to-arrival delay.
    camera_latency_s: Annotated[float, Field(ge=0, le=1.0)] = 0.0
    # How fast the pad's own velocity may change (a pad on a vehicle), m/s^2, 1-sigma.
    target_acceleration_m_s2: NonNegFloat = 0.15
    # Height above the pad: best available source, or one forced.
    height_source: Literal["auto", "pnp", "similar_triangles", "rangefinder"] = "auto"


class LinkConfig(Strict):
    setpoint_rate_hz: Annotated[float, Field(ge=20, le=100)] = 50.0
    # Asked of the autopilot so that a pilot's mode change is seen within ~0.1 s.
    heartbeat_rate_hz: Annotated[float, Field(ge=1, le=50)] = 10.0
    connect_timeout_s: PositiveFloat = 15.0


class TriggerConfig(Strict):
    # now: land at once. rtl: wait until the autopilot is returning (RTL) and within within_m of
    # the pad, then take over (the daemon is started before the flight).
    on: Literal["now", "rtl"] = "now"
    within_m: PositiveFloat = 60.0


class Mission(Strict):
    name: str
    vehicle: str = "../config/vehicle_quad.yaml"
    camera: str = "../config/camera_sim.yaml"
    pad: PadConfig
    trigger: TriggerConfig = TriggerConfig()
    approach: ApproachConfig = ApproachConfig()
    acquisition: AcquisitionConfig = AcquisitionConfig()
    alignment: AlignmentConfig = AlignmentConfig()
    descent: DescentConfig = DescentConfig()
    touchdown: TouchdownConfig = TouchdownConfig()
    retry: RetryConfig = RetryConfig()
    safety: SafetyConfig = SafetyConfig()
    fallback: Literal["land", "hold", "rtl"] = "land"
    estimation: EstimationConfig = EstimationConfig()
    link: LinkConfig = LinkConfig()


class LoadedMission(BaseModel):
    """A mission with the vehicle and camera files it names, all validated."""

    model_config = ConfigDict(frozen=True, arbitrary_types_allowed=True)
    path: Path
    mission: Mission
    vehicle: VehicleConfig
    camera: CameraConfig


# --------------------------------------------------------------------------- loading


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(path, None, problem="file not found") from None
    except OSError as exc:
        raise ConfigError(path, None, problem=f"cannot read: {exc.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(path, None, problem=f"not valid YAML: {where}{problem}") from None
    if not isinstance(data, dict):
        raise ConfigError(path, None, problem=f"expected a mapping at the top, found {type(data).__name__}")
    return data


def _first_error(path: Path, exc: ValidationError) -> ConfigError:
    err = exc.errors(include_url=False)[0]
    field = ".".join(str(p) for p in err["loc"]) or None
    kind = err["type"]
    if kind == "missing":
        return ConfigError(path, field, problem="required field is missing", has_value=False)
    if kind == "extra_forbidden":
        return ConfigError(path, field, err.get("input"), "not a known field (misspelt?)")
    msg = err["msg"].removeprefix("Value error, ")
    return ConfigError(path, field, err.get("input"), msg)


def parse_model(model: type[BaseModel], data: dict[str, Any], path: Path):
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise _first_error(path, exc) from None


def _referenced(mission_path: Path, field: str, value: str) -> Path:
    target = (mission_path.parent / value).resolve()
    if not target.is_file():
        raise ConfigError(mission_path, field, value, f"no such file ({target})")
    return target


def load_camera(path: str | Path) -> CameraConfig:
    path = Path(path)
    return parse_model(CameraConfig, _read_yaml(path), path)


def load_vehicle(path: str | Path) -> VehicleConfig:
    path = Path(path)
    return parse_model(VehicleConfig, _read_yaml(path), path)


def apply_overrides(data: dict[str, Any], overrides: list[str], path: Path) -> dict[str, Any]:
    """Apply `section.field=value` settings (value in YAML syntax) on top of a file's data."""
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ConfigError(path, None, problem=f"override {item!r} is not of the form section.field=value")
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(path, key, text, "cannot set a field inside a non-mapping value")
        node[parts[-1]] = yaml.safe_load(text)
    return data


def load_mission(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> LoadedMission:
    path = Path(path)
    mission = parse_model(Mission, apply_overrides(_read_yaml(path), list(overrides), path), path)
    vehicle = load_vehicle(_referenced(path, "vehicle", mission.vehicle))
    camera = load_camera(_referenced(path, "camera", mission.camera))
    return LoadedMission(path=path, mission=mission, vehicle=vehicle, camera=camera)
