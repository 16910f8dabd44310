"""Simulation scenarios: the world the fake autopilot and the simulated camera share.

A scenario says where the vehicle starts, where the pad truly is (the mission's surveyed
position plus a survey error), the wind, the GPS error, the camera's impairments, scripted
events (a pilot taking over, the camera going blind) and how the autopilot behaves.
Scenario files live in sitl/scenarios/; `companion sim --scenario NAME` finds them by name.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field

from companion import assets
from companion.config import NonNegFloat, PositiveFloat, SafeName, Strict, parse_model, read_yaml_file

SCENARIO_DIR = assets.scenarios()


class Home(Strict):
    latitude_deg: float = 47.397742
    longitude_deg: float = 8.545594
    altitude_amsl_m: float = 488.0


class Start(Strict):
    # Relative to the mission's pad position, metres; the vehicle starts hovering (armed, HOLD).
    north_m: float = -25.0
    east_m: float = 15.0
    height_m: PositiveFloat = 20.0
    heading_deg: float = 0.0


class PadTruth(Strict):
    # Where the pad really is, relative to where the mission says it is.
    survey_error_north_m: float = 0.0
    survey_error_east_m: float = 0.0
    heading_error_deg: float = 0.0
    # A pad on a moving vehicle (a boat, a truck): constant velocity from the scenario start.
    velocity_north_m_s: float = 0.0
    velocity_east_m_s: float = 0.0


class Wind(Strict):
    speed_m_s: NonNegFloat = 0.0
    from_direction_deg: float = 270.0
    gust_sigma_m_s: NonNegFloat = 0.0
    gust_tau_s: PositiveFloat = 2.0


class Gps(Strict):
    bias_north_m: float = 0.0
    bias_east_m: float = 0.0
    bias_down_m: float = 0.0
    # Slow wander of the position estimate (first-order Gauss-Markov) and white noise.
    drift_sigma_m: NonNegFloat = 0.03
    drift_tau_s: PositiveFloat = 60.0
    noise_m: NonNegFloat = 0.005
    # The estimator's own smooth wander (second-order Gauss-Markov): PX4's EKF2 on SIH's GPS,
    # fitted against SIH's truth (sitl/px4), is sigma 0.19 m per horizontal axis with tau 2.3 s,
    # and 0.39 m down with tau 4.2 s (scenario px4_sitl).
    wander_sigma_m: NonNegFloat = 0.0
    wander_tau_s: PositiveFloat = 2.3
    wander_sigma_down_m: NonNegFloat = 0.0
    wander_tau_down_s: PositiveFloat = 4.2
    # The estimator's velocity error of its own (first-order Gauss-Markov), on top of the wander's
    # rate: PX4 EKF2 on SIH reported velocities 0.13-0.32 m/s off per horizontal axis, changing by
    # 0.07-0.10 m/s within 0.5 s, also standing on the ground, and 0.19 m/s off down (0.07 standing),
    # while its position was off by less. Integrated, that velocity drifts from both the truth and the
    # estimate's own position (0.26-0.36 m in 1 s); the autopilot's velocity loop holds it, so the
    # vehicle moves by it. Fitted to those (sigma 0.2 m/s, tau 5 s: scenario px4_sitl).
    velocity_error_sigma_m_s: NonNegFloat = 0.0
    velocity_error_tau_s: PositiveFloat = 5.0
    velocity_error_sigma_down_m_s: NonNegFloat = 0.0
    velocity_error_tau_down_s: PositiveFloat = 6.0
    # The estimator's roll and pitch error (first-order Gauss-Markov per axis): PX4 EKF2 on SIH
    # reported an attitude 13-38 mrad rms off SIH's truth per axis, wandering (autocorrelation
    # about 0.5 at 5 s): scenario px4_sitl. The camera sees the true tilt, the companion is told
    # this one.
    tilt_error_sigma_mrad: NonNegFloat = 0.0
    tilt_error_tau_s: PositiveFloat = 7.0


class Lighting(Strict):
    # Image gain oscillating between min and max with the period (sun and clouds).
    gain_min: PositiveFloat = 1.0
    gain_max: PositiveFloat = 1.0
    period_s: PositiveFloat = 20.0


class CameraFault(Strict):
    # The camera misbehaves once the vehicle's true height first drops below below_height_m, for
    # duration_s: black (lens covered), white (glare, overexposed), freeze (a stuck driver: the last
    # frame again under a new time stamp), garbage (random bytes), truncated (a frame cut short: its
    # lower part grey), slow (the frame rate divided by slow_factor).
    kind: Literal["black", "white", "freeze", "garbage", "truncated", "slow"]
    below_height_m: PositiveFloat
    duration_s: PositiveFloat
    slow_factor: Annotated[float, Field(ge=1, le=30)] = 5.0


class SimCamera(Strict):
    # The true camera, if it differs from the mission's calibrated one (path relative to the
    # scenario file); by default the calibration is exact.
    config: str | None = None
    fps: Annotated[float, Field(gt=0, le=120)] = 30.0
    # Capture-to-delivery delay (exposure, readout, USB, decoding) and its random spread.
    latency_s: NonNegFloat = 0.0
    jitter_s: NonNegFloat = 0.0
    noise_sigma: NonNegFloat = 2.0
    blur_sigma_px: NonNegFloat = 0.0
    lighting: Lighting = Lighting()
    faults: tuple[CameraFault, ...] = ()


class Sun(Strict):
    # Where the sun is (azimuth clockwise from north, elevation above the horizon) and how fast
    # its azimuth turns (a real sun: 0.004 deg/s; a study can make the shadows move fast).
    azimuth_deg: float = 135.0
    elevation_deg: Annotated[float, Field(ge=5, le=90)] = 55.0
    azimuth_rate_deg_s: float = 0.0
    shadows: bool = True  # obstacles and the vehicle cast shadows on the ground and the pad
    vehicle_shadow: bool = True  # the vehicle's own (with shadows)
    # Light kept in a shadow (the sky's light): also what a face turned away from the sun keeps.
    shadow_darkness: Annotated[float, Field(gt=0, le=1)] = 0.55


class Ground(Strict):
    # procedural: the simulator's generated grass-like texture (the default; frames as before);
    # grass, gravel: scikit-image's photographs at their real scale; brick: a running bond of
    # 0.2 x 0.1 m bricks; asphalt: generated, with grain, cracks and stains. These have finer
    # layers near the pad (100 px/m over 8 m, 400 px/m over 2 m) for the last metres.
    texture: Literal["grass", "gravel", "brick", "asphalt", "procedural"] = "procedural"
    # Grass moving in the wind (grass only): it sways by up to this many 1 cm texels, in waves.
    wind_sway_px: Annotated[float, Field(ge=0, le=4)] = 0.0


class Clouds(Strict):
    # Shadows of clouds drifting over the ground (soft-edged, irregular), toward direction_deg.
    count: Annotated[int, Field(ge=0, le=8)] = 0
    size_m: PositiveFloat = 15.0
    speed_m_s: NonNegFloat = 3.0
    direction_deg: float = 60.0
    darkness: Annotated[float, Field(gt=0, le=1)] = 0.7  # light kept under a cloud


class Rangefinder(Strict):
    enabled: bool = True
    max_distance_m: PositiveFloat = 30.0
    noise_m: NonNegFloat = 0.02


# The fake autopilot's PX4 modes (sitl/autopilot.py PX4_MODES).
AutopilotMode = Literal["MANUAL", "ALTCTL", "POSCTL", "READY", "TAKEOFF", "HOLD", "MISSION", "RTL", "LAND",
                        "PRECLAND", "ACRO", "OFFBOARD", "STABILIZED"]


class PilotAction(Strict):
    # The pilot switches mode once, when the vehicle is in while_mode and (if given) its true
    # height has dropped below below_height_m and (if given) after_s have passed since the start
    # and (if during_link_drop) while a scripted link outage is on (the pilot's RC still reaches it).
    below_height_m: PositiveFloat | None = None
    after_s: NonNegFloat | None = None
    during_link_drop: bool = False
    while_mode: AutopilotMode = "OFFBOARD"
    set_mode: Literal["POSCTL", "ALTCTL", "HOLD", "LAND", "RTL"] = "POSCTL"


class ObstacleWaypoint(Strict):
    # Relative to the pad's true centre, metres.
    north_m: float
    east_m: float
    wait_s: NonNegFloat = 0.0  # stands here this long before walking on


OBSTACLE_DEFAULT_SIZE_M = {"person": (1.2, 1.2), "car": (4.4, 1.8), "box": (0.45, 0.45)}
OBSTACLE_DEFAULT_HEIGHT_M = {"person": 1.75, "car": 1.5, "box": 0.4}
LYING_PERSON_SIZE_M = (2.0, 0.9)  # the footprint of a person lying down, by default
OBSTACLE_DEFAULT_LABEL = {"person": "person", "car": "car", "box": None}


class SimObstacle(Strict):
    # Drawn as solids standing on the ground, in perspective, with shadows (see `sun`).
    # person: an upright body (0.5 m across, 0.3 m along, height_m tall) in the middle of its
    # footprint, its sides a real photograph (scikit-image's sample images), so that the real
    # detector can be exercised; car: a body and a cabin; box: a cardboard box.
    kind: Literal["person", "car", "box"]
    # What the simulator's ground-truth detector reports it as; "none": no class covers it.
    label: str | None = None
    # The footprint (along its heading, across): what the safety metrics and the ground-truth
    # detector use; for a person it is the space taken around the body (arms, stride).
    size_m: tuple[PositiveFloat, PositiveFloat] | None = None
    height_m: PositiveFloat | None = None  # person 1.75, car 1.5, box 0.4
    # A person lying on the ground (resting, fallen): height_m long along the heading, head at
    # the front, 0.25 m thick, the photograph on top; footprint 2.0 x 0.9 m unless size_m says.
    # flat: the photograph itself lying on the ground over the footprint (no height, no shadow),
    # as the simulator drew people before they were solid: what a detector trained on photographs
    # of people sees from above.
    posture: Literal["standing", "lying", "flat"] = "standing"
    heading_deg: float = 0.0
    photo: Literal["astronaut", "camera"] = "camera"
    path: tuple[ObstacleWaypoint, ...] = Field(min_length=1)
    speed_m_s: PositiveFloat = 1.2
    # It appears at the first waypoint once the vehicle's true height first drops below
    # appears_below_height_m and (if given) appears_after_s have passed; neither: from the start.
    appears_below_height_m: PositiveFloat | None = None
    appears_after_s: NonNegFloat | None = None
    # Gone after the last waypoint's wait (walked out of the scene); otherwise it stays there.
    leaves: bool = False

    @property
    def size(self) -> tuple[float, float]:
        if self.size_m is None and self.kind == "person" and self.posture == "lying":
            return LYING_PERSON_SIZE_M
        return self.size_m or OBSTACLE_DEFAULT_SIZE_M[self.kind]

    @property
    def height(self) -> float:
        return self.height_m or OBSTACLE_DEFAULT_HEIGHT_M[self.kind]

    @property
    def detector_label(self) -> str | None:
        if self.label == "none":
            return None
        return self.label or OBSTACLE_DEFAULT_LABEL[self.kind]


class IntruderWaypoint(Strict):
    # Relative to the pad's true centre and the ground, metres.
    north_m: float
    east_m: float
    height_m: PositiveFloat
    wait_s: NonNegFloat = 0.0  # hovers here this long before flying on


class SimIntruder(Strict):
    # Another multirotor: flies its path (straight legs at speed_m_s); seen by the ground node's
    # camera, never by the companion's own.
    path: tuple[IntruderWaypoint, ...] = Field(min_length=1)
    speed_m_s: PositiveFloat = 4.0
    accel_m_s2: PositiveFloat = 3.0  # speeds up and brakes at each waypoint, as a multirotor does
    width_m: PositiveFloat = 0.56  # rotor tip to rotor tip
    arms: Literal[4, 6] = 4
    heading_deg: float = 0.0
    # Starts at the first waypoint once the vehicle's true height first drops below
    # appears_below_height_m and (if given) appears_after_s have passed; neither: from the start.
    appears_below_height_m: PositiveFloat | None = None
    appears_after_s: NonNegFloat | None = None
    leaves: bool = True  # gone after the last waypoint's wait


class GroundNode(Strict):
    # A ground observer node (`companion observe`, the product's own code) by the pad, its camera
    # looking up; it sees the vehicle and the intruders and sends ADSB_VEHICLE reports.
    config: str = "../../config/observer_sim.yaml"  # the node's configuration, relative to the scenario file
    north_m: float = 0.0  # from the pad's true centre
    east_m: float = 0.0
    height_m: PositiveFloat = 0.3  # camera above the ground
    fps: Annotated[float, Field(gt=0, le=60)] = 10.0
    noise_sigma: NonNegFloat = 2.0
    vehicle_width_m: PositiveFloat = 0.56  # the landing vehicle's own look
    # Node outputs (pymavlink URLs) besides the ones the simulator wires up, e.g. a ground station.
    extra_outputs: tuple[str, ...] = ()
    # Where the node's camera really points, if not as its configuration says (a mounting error).
    pointing_error_deg: NonNegFloat = 0.0
    # model: the node's configured detector; ground_truth: the true silhouette boxes (tests of the
    # ranging, tracking and reporting apart from any model).
    detector: Literal["model", "ground_truth"] = "model"


class SimDetector(Strict):
    # The simulator's ground-truth obstacle detector (mission safety.obstacles.source:
    # ground_truth): true boxes with pixel noise, dropped at random, plus random false alarms.
    miss_probability: Annotated[float, Field(ge=0, lt=1)] = 0.0
    false_alarms_per_frame: NonNegFloat = 0.0
    box_noise_px: NonNegFloat = 2.0
    # Fraction of an obstacle's box that must be inside the image for it to be reported.
    min_visible_fraction: Annotated[float, Field(gt=0, le=1)] = 0.3


class LinkDrop(Strict):
    # The MAVLink link goes silent both ways (a radio or cable outage) once the vehicle's true
    # height first drops below below_height_m and (if given) after_s have passed, for duration_s.
    below_height_m: PositiveFloat | None = None
    after_s: NonNegFloat | None = None
    duration_s: PositiveFloat


class VehicleFault(Strict):
    # Once the vehicle's true height first drops below below_height_m (if given) and after_s have
    # passed since the start (if given): gps_glitch (the autopilot's position jumps by jump_*_m for
    # duration_s, then comes back), ekf_reset (its local position steps by jump_*_m and stays),
    # rangefinder_dropout (no DISTANCE_SENSOR for duration_s), rangefinder_spikes (for duration_s,
    # a third of the readings anywhere in its range), battery_failsafe (the autopilot switches to
    # `action` by itself, as on a low battery).
    kind: Literal["gps_glitch", "ekf_reset", "rangefinder_dropout", "rangefinder_spikes", "battery_failsafe"]
    below_height_m: PositiveFloat | None = None
    after_s: NonNegFloat | None = None
    duration_s: PositiveFloat = 2.0
    jump_north_m: float = 0.0
    jump_east_m: float = 0.0
    action: Literal["RTL", "LAND"] = "RTL"


class Autopilot(Strict):
    # PX4 COM_OF_LOSS_T and COM_OBL_RC_ACT (simplified to hold or land).
    offboard_loss_timeout_s: PositiveFloat = 1.0
    offboard_loss_action: Literal["hold", "land"] = "hold"
    # PX4 COM_DISARM_LAND
    auto_disarm_s: NonNegFloat = 2.0
    heartbeat_rate_hz: PositiveFloat = 1.0
    # PX4 refuses SET_MESSAGE_INTERVAL for HEARTBEAT (it stays at 1 Hz); CURRENT_MODE is sent
    # at the rate asked for, whenever the status changed (PX4 v1.15+).
    heartbeat_rate_settable: bool = False
    land_speed_m_s: PositiveFloat = 0.7
    rtl_altitude_m: PositiveFloat = 30.0
    # The autopilot's clock (time_boot_ms, time_usec) against the wall clock: PX4's lockstep SITL
    # clock fell 0.5-1.1 s behind in 2 min on a loaded 2-core machine (rate ~0.99).
    clock_rate: Annotated[float, Field(gt=0.5, lt=2.0)] = 1.0
    clock_offset_s: NonNegFloat = 0.0
    # PX4's multicopter land detector (LNDMC_*): ground contact needs a commanded descent of at
    # least 1.1 x z_vel_max, |vz| below z_vel_max, horizontal speed below xy_vel_max and low
    # thrust; landed after trigger_time_s of it (three hysteresis stages of a third each).
    land_detector: Literal["px4", "simple"] = "px4"
    lndmc_z_vel_max_m_s: PositiveFloat = 0.25
    lndmc_xy_vel_max_m_s: PositiveFloat = 1.5
    lndmc_trig_time_s: PositiveFloat = 1.0


class Airframe(Strict):
    # Velocity loop: PI on ground velocity, acceleration limited (first-order-like response).
    velocity_gain_per_s: PositiveFloat = 3.0
    vertical_velocity_gain_per_s: PositiveFloat = 4.0  # PX4 MPC_Z_VEL_P_ACC
    velocity_integral_per_s2: NonNegFloat = 1.5
    max_horizontal_accel_m_s2: PositiveFloat = 4.0
    # PX4 MPC_ACC_UP_MAX / MPC_ACC_DOWN_MAX: braking a descent is an upward acceleration.
    max_up_accel_m_s2: PositiveFloat = 4.0
    max_down_accel_m_s2: PositiveFloat = 3.0
    max_horizontal_speed_m_s: PositiveFloat = 10.0
    max_yaw_rate_deg_s: PositiveFloat = 60.0
    # Air drag per unit relative air speed (1/s): how hard wind pushes the vehicle.
    drag_per_s: NonNegFloat = 0.35
    # Height of the reference point above the ground when landed.
    gear_height_m: NonNegFloat = 0.0


class Scenario(Strict):
    name: SafeName  # names the flight-record folder
    description: str = ""
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 1  # numpy's seeds are non-negative
    time_limit_s: PositiveFloat = 120.0
    home: Home = Home()
    start: Start = Start()
    pad: PadTruth = PadTruth()
    wind: Wind = Wind()
    gps: Gps = Gps()
    camera: SimCamera = SimCamera()
    sun: Sun = Sun()
    ground: Ground = Ground()
    clouds: Clouds = Clouds()
    rangefinder: Rangefinder = Rangefinder()
    pilot: tuple[PilotAction, ...] = ()
    link_drops: tuple[LinkDrop, ...] = ()
    vehicle_faults: tuple[VehicleFault, ...] = ()
    obstacles: tuple[SimObstacle, ...] = Field(default=(), max_length=8)
    detector: SimDetector = SimDetector()
    intruders: tuple[SimIntruder, ...] = Field(default=(), max_length=4)
    ground_node: GroundNode | None = None
    # Mission settings this scenario runs the companion with (section.field=value, as --set),
    # e.g. the simulator's ground-truth obstacle detector; `--set` on the command line wins.
    mission_overrides: tuple[str, ...] = ()
    autopilot: Autopilot = Autopilot()
    airframe: Airframe = Airframe()


def scenario_path(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    return SCENARIO_DIR / f"{name_or_path}.yaml"


def load_scenario(name_or_path: str) -> tuple[Scenario, Path]:
    path = scenario_path(name_or_path)
    return parse_model(Scenario, read_yaml_file(path), path), path
