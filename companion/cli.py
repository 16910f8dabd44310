"""`companion` command line: thin verbs over the library.

    companion run --mission M --connect URL [--camera SPEC]   land a real vehicle (now or on its trigger)
    companion sim --mission M [--scenario S] [--json]         the same landing, simulated
    companion safety-study [--runs N]                         seeded random safety scenarios, one table
    companion replay VIDEO --mission M                        the perception on a recorded flight
    companion bench | ranging | report DIR | reference        figures, and the configuration reference
    companion calibrate | make-board | make-pad               camera calibration, printable sheets
    companion make-dataset | train | eval | quantize          the detectors (pattern pad, drones): data, training, metrics, INT8
    companion observe --config C [--sim S]                    ground observer node: drones -> ADSB_VEHICLE
"""

from __future__ import annotations

import asyncio
import json
import logging
import signal
import sys
import time

import click

from .config import ARUCO_DICTIONARIES, ARUCO_DICTIONARY_SIZES, load_mission
from .errors import CompanionError, ConfigError

log = logging.getLogger("companion")

# The optional packages (pyproject.toml's extras) and the extra that brings each: the drone's
# base install runs `companion run` without them.
EXTRA_OF_MODULE = {"skimage": "sim", "matplotlib": "print", "PIL": "print", "pycocotools": "eval",
                   "torch": "train", "onnx": "train"}


def _setup_logging(level: str, stream=sys.stderr) -> None:
    logging.basicConfig(level=getattr(logging, level.upper()), stream=stream,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    # The landing's own transitions are printed by the phase printer, not twice.
    logging.getLogger("companion.landing").setLevel(logging.WARNING)


def _fail(exc: CompanionError):
    click.echo(f"error: {exc}", err=True)
    sys.exit(exc.exit_code)


def stop_on_signals() -> asyncio.Event:
    """An event set by SIGTERM or SIGINT: the landing then hands the vehicle to its fallback."""
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    return stop


class PhasePrinter:
    """Prints each phase as it starts, with the time since the landing began."""

    def __init__(self, stream) -> None:
        self.stream = stream
        self.t0 = time.monotonic()

    def __call__(self, phase, reason: str) -> None:
        click.echo(f"[{time.monotonic() - self.t0:6.1f} s] {phase.value:<15} {reason}", file=self.stream)


class OneLineErrors(click.Group):
    """Every error a user can cause ends in one line on stderr and its exit code (2 for bad input),
    never a traceback; `--log-level debug` shows the traceback too."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        debug = "debug" in (args if args is not None else sys.argv[1:])
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except click.exceptions.Exit as exc:
            sys.exit(exc.exit_code)
        except click.Abort:
            click.echo("aborted", err=True)
            sys.exit(1)
        except click.UsageError as exc:
            if debug:
                log.exception("usage error")
            click.echo(f"error: {exc.format_message()}", err=True)
            sys.exit(exc.exit_code)
        except CompanionError as exc:
            if debug:
                log.exception("error")
            _fail(exc)
        except ModuleNotFoundError as exc:  # a verb of an extra the base install leaves out
            if debug:
                log.exception("missing package")
            extra = EXTRA_OF_MODULE.get((exc.name or "").split(".")[0])
            hint = f": pip install 'companion[{extra}]'" if extra else ""
            click.echo(f"error: this needs the Python package {exc.name!r}, not installed{hint}", err=True)
            sys.exit(1)
        except OSError as exc:  # an --out or --record-dir that cannot be written, a name too long
            if debug:
                log.exception("error")
            where = f"{exc.filename}: " if exc.filename else ""
            click.echo(f"error: {where}{exc.strerror or exc}", err=True)
            sys.exit(2)
        sys.exit(rv if isinstance(rv, int) else 0)


@click.group(cls=OneLineErrors)
@click.option("--log-level", default="warning", type=click.Choice(["debug", "info", "warning", "error"]),
              show_default=True)
@click.pass_context
def main(ctx: click.Context, log_level: str) -> None:
    """Precision landing companion for MAVLink multicopters."""
    ctx.obj = {"log_level": log_level}


@main.command()
@click.option("--mission", "mission_path", required=True, type=click.Path(dir_okay=False), help="mission YAML")
@click.option("--connect", "url", required=True, help="MAVSDK URL: udpin://0.0.0.0:14540, udpout://HOST:PORT, serial:///dev/ttyAMA0:921600")
@click.option("--camera", "camera_spec", default="0", show_default=True,
              help="OpenCV VideoCapture source: device index, file, RTSP URL or GStreamer pipeline; or "
                   "render:mavlink, frames rendered from the pose the autopilot reports (for PX4 / ArduPilot SITL)")
@click.option("--render-url", default=None,
              help="with --camera render:mavlink: pymavlink URL of its own connection (default: beside a udpout:// --connect)")
@click.option("--render-scenario", default=None,
              help="with --camera render:mavlink: draw the obstacles of this scenario (name or YAML path) too")
@click.option("--record-dir", default="runs", show_default=True, type=click.Path(file_okay=False),
              help="where the flight record folder goes")
@click.option("--now", is_flag=True, help="land at once, whatever the mission's trigger says")
@click.pass_context
def run(ctx: click.Context, mission_path: str, url: str, camera_spec: str, render_url: str | None,
        render_scenario: str | None, record_dir: str, now: bool) -> None:
    """Connect to the autopilot and land on the mission's pad (at once, or on its trigger)."""
    _setup_logging(ctx.obj["log_level"])
    from .daemon import check_side_connections, fly_landing, make_obstacle_detector, make_pad_detector
    from .vehicle.landing_target import url_problem

    problem = url_problem(url, "mavsdk")
    if problem:
        raise click.BadParameter(f"{url!r}: {problem}", param_hint="--connect")
    writable_output(record_dir, "--record-dir", is_folder=True)
    # Everything that can be wrong with the files, models, URLs and the camera, before anything
    # is sent to the vehicle.
    loaded = load_mission(mission_path, ["trigger.when=now"] if now else [], override_source="--now")
    obstacle_detector = make_obstacle_detector(loaded)
    pad_detector = make_pad_detector(loaded)
    check_side_connections(loaded, url)
    frames = _frame_source(camera_spec, loaded, url, render_url, render_scenario)
    from pathlib import Path

    from .records import FlightRecorder, new_run_folder
    from .vehicle.mavsdk_link import MavsdkLink

    async def go(recorder):
        link = MavsdkLink(url, loaded.mission.link)
        try:
            await link.connect()
            return await fly_landing(loaded, link, frames, on_transition=PhasePrinter(sys.stdout), recorder=recorder,
                                     stop_requested=stop_on_signals(), obstacle_detector=obstacle_detector,
                                     pad_detector=pad_detector)
        finally:
            await link.close()

    recorder = FlightRecorder(new_run_folder(Path(record_dir), f"run-{loaded.mission.name}"))
    try:
        result = asyncio.run(go(recorder))
    except CompanionError as exc:
        recorder.close({"outcome": "error", "reason": str(exc)})
        _fail(exc)
    recorder.close({"outcome": result.outcome.value, "reason": result.reason, "retries": result.retries,
                    "holds": result.holds, "time_per_phase_s": result.time_per_phase(),
                    "height_sources": result.height_sources, "perception": result.perception,
                    "landing_estimate": result.landing_estimate})
    click.echo(f"outcome: {result.outcome.value} ({result.reason}); flight record: {recorder.folder}")
    sys.exit(0 if result.landed or _stopped_cleanly(result) else 1)


@main.command()
@click.option("--mission", "mission_path", default="missions/demo.yaml", show_default=True,
              type=click.Path(dir_okay=False), help="mission YAML")
@click.option("--scenario", "scenario_name", default="calm", show_default=True,
              help="scenario name (sitl/scenarios/NAME.yaml) or a path to a scenario YAML")
@click.option("--json", "as_json", is_flag=True, help="print the outcome as JSON on stdout")
@click.option("--set", "overrides", multiple=True, metavar="SECTION.FIELD=VALUE",
              help="override a mission setting, e.g. --set estimation.latency_compensation=false")
@click.option("--record-dir", default="runs", show_default=True, type=click.Path(file_okay=False),
              help="where the flight record folder goes")
@click.option("--record-video", is_flag=True, help="also record the camera stream (camera.mp4 + camera.csv) for replay")
@click.pass_context
def sim(ctx: click.Context, mission_path: str, scenario_name: str, as_json: bool, overrides: tuple[str, ...],
        record_dir: str, record_video: bool) -> None:
    """Fly the mission against the embedded fake autopilot and simulated camera."""
    _setup_logging(ctx.obj["log_level"])
    from sitl.run import simulate
    from sitl.scenario import load_scenario

    writable_output(record_dir, "--record-dir", is_folder=True)
    scenario, scenario_path = load_scenario(scenario_name)
    loaded = load_mission(mission_path, overrides, override_source="--set",
                          scenario=(scenario_path, scenario.mission_overrides))
    _check_simulation_files(loaded, scenario, scenario_path)
    out = sys.stderr if as_json else sys.stdout
    click.echo(f"mission {loaded.mission.name} ({mission_path}), scenario {scenario.name}: {scenario.description}", file=out)
    from pathlib import Path

    from .records import FlightRecorder, new_run_folder

    recorder = FlightRecorder(new_run_folder(Path(record_dir), f"sim-{scenario.name}"))

    async def go():
        return await simulate(loaded, scenario, scenario_path, on_transition=PhasePrinter(out), recorder=recorder,
                              stop_requested=stop_on_signals(),
                              video_path=recorder.folder / "camera.mp4" if record_video else None)

    try:
        outcome = asyncio.run(go())
    except CompanionError as exc:
        _fail(exc)
    summary = outcome.summary()
    if as_json:
        click.echo(json.dumps(summary, indent=2))
    else:
        err = summary["landing_error_m"]
        click.echo(f"outcome: {summary['outcome']} ({summary['reason']})")
        if err is not None:
            td = summary["autopilot"]["touchdown"]
            click.echo(f"landing error (simulator's truth): {err * 100:.1f} cm (north {td['error_north_m'] * 100:+.1f} cm, "
                       f"east {td['error_east_m'] * 100:+.1f} cm), heading error {td['yaw_error_deg']:+.1f} deg")
        else:
            click.echo("landing error: no touchdown")
        ap = summary["autopilot"]
        click.echo(f"flight record: {recorder.folder}")
        holds = [t["reason"] for t in summary.get("transitions", []) if t["phase"] == "safety_hold"]
        if summary["holds"]:
            click.echo(f"safety holds: {summary['holds']} ({'; '.join(holds)})")
        click.echo(f"duration: {summary['duration_s']} s, retries: {summary['retries']}, longest setpoint gap in "
                   f"offboard: {ap['max_setpoint_gap_excluding_host_stalls_s'] * 1000:.0f} ms "
                   f"({ap['max_setpoint_gap_s'] * 1000:.0f} ms counting {ap['host_stalls']} freezes of this machine by its host)")
    r = outcome.result
    sys.exit(0 if r is not None and (r.landed or _stopped_cleanly(r)) else 1)


@main.command()
@click.option("--config", "config_path", default="config/observer_sim.yaml", show_default=True,
              type=click.Path(dir_okay=False), help="observer node YAML")
@click.option("--set", "overrides", multiple=True, metavar="SECTION.FIELD=VALUE", help="override a setting")
@click.option("--duration", type=click.FloatRange(min=0, min_open=True, max=1e7), default=None,
              help="stop after this many seconds (default: until Ctrl-C)")
@click.option("--sim", "scenario_name", default=None,
              help="run the node in simulation over a scenario with a ground_node (e.g. observer_heights) and "
                   "print the table of true vs measured heights")
@click.option("--mission", "mission_path", default="missions/demo.yaml", show_default=True,
              type=click.Path(dir_okay=False), help="with --sim: the mission that places the pad")
@click.pass_context
def observe(ctx: click.Context, config_path: str, overrides: tuple[str, ...], duration: float | None,
            scenario_name: str | None, mission_path: str) -> None:
    """Ground observer node: detect drones from the ground, track them, measure their height and
    report them as ADSB_VEHICLE."""
    _setup_logging(ctx.obj["log_level"])
    from .config import load_observer

    if scenario_name is not None:
        from sitl.observer_study import format_height_table, observe_in_sim
        from sitl.scenario import load_scenario

        scenario, scenario_path = load_scenario(scenario_name)
        loaded = load_mission(mission_path, scenario=(scenario_path, scenario.mission_overrides))
        if scenario.ground_node is None:
            raise ConfigError(scenario_path, "ground_node", problem="needed by --sim (the node to run)", has_value=False)
        click.echo(f"scenario {scenario.name}: {scenario.description}")
        record = observe_in_sim(loaded, scenario, scenario_path, overrides=overrides)
        click.echo(f"node: {record['frames']} frames processed, {len(record['reports'])} ADSB_VEHICLE reports sent")
        click.echo(format_height_table(record["table"]))
        return
    from .observer.node import ObserverNode
    from .sensors.frames import VideoCaptureSource
    from .vehicle.landing_target import url_problem

    node_cfg = load_observer(config_path, overrides)
    o = node_cfg.observer
    # The outputs and the camera, checked before the node starts sending.
    for i, out_url in enumerate(o.output.urls):
        if url_problem(out_url, "pymavlink"):
            raise ConfigError(node_cfg.path, f"output.urls.{i}", out_url, url_problem(out_url, "pymavlink"))
    problem = VideoCaptureSource(o.source).probe()
    if problem:
        raise ConfigError(node_cfg.path, "source", o.source, problem)
    node = ObserverNode(node_cfg)
    click.echo(f"observer {o.name}: camera {o.source}, reports to {', '.join(o.output.urls)}")
    frames = VideoCaptureSource(o.source)

    async def go():
        frames.start()
        try:
            await node.run(frames, stop_on_signals(), duration)
        finally:
            frames.stop()
            node.close()

    try:
        asyncio.run(go())
    except CompanionError as exc:
        _fail(exc)
    click.echo(f"{node.frames_processed} frames, {len(node.reports)} reports sent")


def _check_simulation_files(loaded, scenario, scenario_path) -> None:
    """The files a simulation will read besides the mission (the scenario's true camera, its
    ground node's configuration, the mission's models), loaded once before anything starts."""
    from .config import load_camera, load_observer
    from .daemon import make_obstacle_detector, make_pad_detector

    base = scenario_path.parent
    if scenario.camera.config is not None:
        load_camera((base / scenario.camera.config).resolve())
    if scenario.ground_node is not None:
        load_observer((base / scenario.ground_node.config).resolve(), need_model=scenario.ground_node.detector == "model")
    make_pad_detector(loaded)
    if loaded.mission.safety.obstacles.source != "ground_truth":
        make_obstacle_detector(loaded)


def _frame_source(camera_spec: str, loaded, connect_url: str, render_url: str | None, render_scenario: str | None):
    from .sensors.frames import VideoCaptureSource

    if camera_spec != "render:mavlink":
        source = VideoCaptureSource(camera_spec, loaded.mission.estimation.camera_latency_s)
        problem = source.probe()  # opened and read once, before the vehicle is touched
        if problem:
            raise click.BadParameter(f"{camera_spec!r}: {problem}", param_hint="--camera")
        return source
    from sitl.mavlink_camera import MavlinkRenderSource
    from sitl.scenario import load_scenario

    from .vehicle.landing_target import pymavlink_url

    render_url = render_url or pymavlink_url(connect_url)
    if render_url is None:
        raise click.UsageError("--camera render:mavlink needs --render-url for this --connect URL")
    from .vehicle.landing_target import url_problem

    if url_problem(render_url, "pymavlink"):
        raise click.BadParameter(f"{render_url!r}: {url_problem(render_url, 'pymavlink')}", param_hint="--render-url")
    scenario = load_scenario(render_scenario)[0] if render_scenario else None
    return MavlinkRenderSource(render_url, loaded, scenario)


def writable_output(path: str | None, option: str, is_folder: bool = False) -> None:
    """An output's place must be a folder this process may write into (the first one that exists
    on the way up, as missing ones are made): checked before the work whose result goes there."""
    import os
    from pathlib import Path

    if path is None:
        return
    target = Path(path)
    if is_folder and target.exists() and not target.is_dir():
        raise click.BadParameter(f"{path!r}: exists and is not a folder", param_hint=option)
    if not is_folder and target.is_dir():
        raise click.BadParameter(f"{path!r}: is a folder, not a file", param_hint=option)
    place = target if is_folder else target.parent
    while not place.exists() and place != place.parent:
        place = place.parent
    if not place.is_dir():
        raise click.BadParameter(f"{path!r}: {place} is not a folder", param_hint=option)
    if not os.access(place, os.W_OK | os.X_OK):
        raise click.BadParameter(f"{path!r}: {place} is not writable", param_hint=option)


def _stopped_cleanly(result) -> bool:
    """Asked to stop (SIGTERM), and the vehicle was handed to its fallback: a clean exit."""
    return result.outcome.value == "fallback" and result.reason == "companion asked to stop"


@main.command()
@click.argument("folder", type=click.Path(file_okay=False))
def report(folder: str) -> None:
    """Rebuild a flight record's report.png from its log."""
    from .records import write_report

    click.echo(f"wrote {write_report(folder)}")


@main.command()
@click.option("--mission", "mission_path", default="missions/demo.yaml", show_default=True,
              type=click.Path(dir_okay=False), help="mission YAML (pad and camera)")
@click.option("--seed", default=0, show_default=True, type=click.IntRange(0, 2**32 - 1), help="random seed of the rendered views")
def ranging(mission_path: str, seed: int) -> None:
    """Print height above the pad by similar triangles and by PnP against simulated truth."""
    from sitl.ranging_study import format_table, ranging_table

    try:
        loaded = load_mission(mission_path)
    except CompanionError as exc:
        _fail(exc)
    rows = ranging_table(loaded, seed=seed)
    from .pads import pad_geometry_of

    click.echo(f"height above pad, {pad_geometry_of(loaded.mission.pad).size_m} m {loaded.mission.pad.type} pad, camera {loaded.camera.image_size[0]}x"
               f"{loaded.camera.image_size[1]} (median of the views in which the pad was found)")
    click.echo(format_table(rows))


def _board_spec(board: str, squares: str, square_mm: float, marker_mm: float, dictionary: str):
    from .calibration import BoardSpec

    try:
        sx, sy = (int(v) for v in squares.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"expected COLSxROWS such as 7x5, got {squares!r}", param_hint="--squares") from None
    if not (2 <= sx <= MAX_BOARD_SQUARES and 2 <= sy <= MAX_BOARD_SQUARES):
        raise click.BadParameter(f"{squares!r}: each side needs 2 to {MAX_BOARD_SQUARES} squares", param_hint="--squares")
    if board == "charuco" and sx * sy // 2 > ARUCO_DICTIONARY_SIZES[dictionary]:
        raise click.BadParameter(f"{squares!r}: a ChArUco board of {sx}x{sy} squares needs {sx * sy // 2} markers, more "
                                 f"than {dictionary} has ({ARUCO_DICTIONARY_SIZES[dictionary]})", param_hint="--squares")
    if max(sx, sy) * square_mm > MAX_SHEET_MM:
        raise click.BadParameter(f"{square_mm:g}: {max(sx, sy)} squares of {square_mm:g} mm make a sheet over "
                                 f"{MAX_SHEET_MM / 1000:g} m", param_hint="--square-mm")
    if board == "charuco" and not marker_mm < square_mm:
        raise click.BadParameter(f"marker size {marker_mm} mm must be smaller than the square size {square_mm} mm",
                                 param_hint="--marker-mm")
    return BoardSpec(board, sx, sy, square_mm / 1000.0, marker_mm / 1000.0, dictionary)


MAX_BOARD_SQUARES = 40
MAX_SHEET_MM = 1200.0  # a printed sheet up to A0; 300 dpi images of larger ones exhaust memory
MAX_SHEET_PIXELS = 30000  # per side of a printable PNG


BOARD_OPTIONS = [
    click.option("--board", type=click.Choice(["charuco", "checkerboard"]), default="charuco", show_default=True),
    click.option("--squares", default="7x5", show_default=True, help="squares across x down"),
    click.option("--square-mm", type=click.FloatRange(min=0, min_open=True, max=1000), default=30.0, show_default=True),
    click.option("--marker-mm", type=click.FloatRange(min=0, min_open=True, max=1000), default=22.0, show_default=True,
                 help="ChArUco marker side"),
    click.option("--dictionary", default="DICT_4X4_50", show_default=True, type=click.Choice(ARUCO_DICTIONARIES)),
]


def board_options(f):
    for opt in reversed(BOARD_OPTIONS):
        f = opt(f)
    return f


@main.command()
@click.option("--images", "images_dir", type=click.Path(file_okay=False), help="folder of calibration images")
@click.option("--camera", "camera_spec", default=None, help="or a live camera (VideoCapture source)")
@click.option("--views", default=25, show_default=True, type=click.IntRange(1, 1000), help="live camera: views to collect")
@board_options
@click.option("--model", type=click.Choice(["simple", "standard", "full"]), default="standard", show_default=True,
              help="distortion: simple = k1, k2; standard = k1, k2, p1, p2, k3; full = rational")
@click.option("--max-rms", type=click.FloatRange(min=0, min_open=True, max=1e6), default=1.0, show_default=True, help="refuse a calibration worse than this (px)")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="camera YAML to write")
def calibrate(images_dir, camera_spec, views, board, squares, square_mm, marker_mm, dictionary, model, max_rms, out_path):
    """Calibrate a camera from board views and write its camera file."""
    from pathlib import Path

    from .calibration import calibrate_views, check_and_write, load_images

    spec = _board_spec(board, squares, square_mm, marker_mm, dictionary)
    writable_output(out_path, "--out")
    if images_dir is None and camera_spec is not None:
        from .sensors.frames import VideoCaptureSource

        problem = VideoCaptureSource(camera_spec).probe()
        if problem:
            raise click.BadParameter(f"{camera_spec!r}: {problem}", param_hint="--camera")
    try:
        if images_dir:
            images, names = load_images(Path(images_dir))
        elif camera_spec is not None:
            images, names = _collect_live_views(camera_spec, spec, views), None
        else:
            raise click.UsageError("give --images DIR or --camera SOURCE")
        cal = calibrate_views(images, spec, model, names)
        check_and_write(cal, Path(out_path), max_rms)
    except CompanionError as exc:
        _fail(exc)
    k = cal.camera_matrix
    click.echo(f"{cal.views_used}/{cal.views_total} views, RMS reprojection error {cal.rms_px:.3f} px, "
               f"board seen over {cal.coverage_fraction * 100:.0f} % of the image")
    if cal.coverage_fraction < 0.5:
        click.echo("warning: the board covered under half of the image; the distortion near the edges is guessed. "
                   "Add views with the board near the corners.", err=True)
    click.echo(f"fx {k[0, 0]:.2f}  fy {k[1, 1]:.2f}  cx {k[0, 2]:.2f}  cy {k[1, 2]:.2f}  distortion "
               + " ".join(f"{v:+.5f}" for v in cal.distortion))
    click.echo(f"wrote {out_path}")


def _collect_live_views(camera_spec: str, spec, views: int, interval_s: float = 0.7, timeout_s: float = 180.0):
    import cv2

    from .calibration import BoardFinder
    from .sensors.frames import VideoCaptureSource

    finder = BoardFinder(spec)
    src = VideoCaptureSource(camera_spec)
    src.start()
    kept, seq, last, t0 = [], 0, 0.0, time.monotonic()
    try:
        while len(kept) < views and time.monotonic() - t0 < timeout_s:
            frame = src._wait_newer(seq, 1.0)
            if frame is None:
                continue
            seq = frame.seq
            if frame.timestamp - last < interval_s:
                continue
            gray = cv2.cvtColor(frame.image, cv2.COLOR_BGR2GRAY)
            if finder.find(gray) is not None:
                kept.append(gray)
                last = frame.timestamp
                click.echo(f"view {len(kept)}/{views}: move the board to a new place and angle", err=True)
    finally:
        src.stop()
    return kept


@main.command("make-board")
@board_options
@click.option("--out", "out_stem", default="calibration-board", show_default=True, help="output path without suffix")
def make_board(board, squares, square_mm, marker_mm, dictionary, out_stem):
    """Write a printable calibration board (PNG and PDF, true scale)."""
    from pathlib import Path

    from .printing import write_sheet

    spec = _board_spec(board, squares, square_mm, marker_mm, dictionary)
    writable_output(out_stem, "--out")
    img = spec.draw(px_per_m=300 / 0.0254)
    caption = (f"{board} {spec.squares_x}x{spec.squares_y}, squares {square_mm:g} mm"
               + (f", markers {marker_mm:g} mm, {dictionary}" if board == "charuco" else ""))
    for p in write_sheet(img, spec.size_m, Path(out_stem), caption):
        click.echo(f"wrote {p}")


@main.command("make-pad")
@click.option("--mission", "mission_path", default="missions/demo.yaml", show_default=True, type=click.Path(dir_okay=False))
@click.option("--out", "out_stem", default="pad", show_default=True, help="output path without suffix")
@click.option("--dpi", default=150, show_default=True, type=click.IntRange(20, 600), help="resolution of the PNG and the PDF")
def make_pad(mission_path, out_stem, dpi):
    """Write the mission's pad as a printable sheet (PNG and PDF, true scale)."""
    from pathlib import Path

    from .pads import SMALL_HALF_SIDE, ArucoPadGeometry, pad_geometry_of
    from .printing import write_sheet

    writable_output(out_stem, "--out")
    loaded = load_mission(mission_path)
    pad = pad_geometry_of(loaded.mission.pad)
    side_px = pad.size_m * dpi / 0.0254
    if side_px > MAX_SHEET_PIXELS:
        raise click.BadParameter(f"{dpi}: a {pad.size_m:g} m pad at {dpi} dpi is {side_px:.0f} px a side, more than "
                                 f"{MAX_SHEET_PIXELS}; lower --dpi", param_hint="--dpi")
    img = pad.draw(px_per_m=dpi / 0.0254)
    if isinstance(pad, ArucoPadGeometry):
        markers = ", ".join(f"id {m.id}: {m.size_m * 1000:.0f} mm at ({m.x_m * 1000:+.0f}, {m.y_m * 1000:+.0f}) mm"
                            for m in pad.markers)
        caption = f"ArUco pad {pad.size_m * 1000:.0f} mm, {pad.dictionary_name}; top edge = pad heading; {markers}"
    else:
        centres = ", ".join(f"({x * 1000:+.0f}, {y * 1000:+.0f})" for x, y in pad.marker_centres_m)
        caption = (f"Pattern pad {pad.size_m * 1000:.0f} mm, outer ring {pad.pad_ring_radius_m * 2000:.0f} mm; "
                   f"small patterns {SMALL_HALF_SIDE * 2 * pad.size_m * 1000:.0f} mm at {centres} mm "
                   f"(x to the top edge = heading, y right); landing point = centre")
    for p in write_sheet(img, (pad.size_m, pad.size_m), Path(out_stem), caption):
        click.echo(f"wrote {p}")


@main.command()
@click.option("--mission", "mission_path", default="missions/demo.yaml", show_default=True, type=click.Path(dir_okay=False))
@click.option("--frames", default=40, show_default=True, type=click.IntRange(1, 10000),
              help="rendered frames (a descent from 20 m to 1 m)")
@click.option("--repeats", default=3, show_default=True, type=click.IntRange(1, 1000), help="passes over the frames")
@click.option("--threads", default=2, show_default=True, type=click.IntRange(1, 64), help="onnxruntime intra-op threads")
@click.option("--json-out", type=click.Path(dir_okay=False), default=None, help="also write the figures as JSON")
def bench(mission_path, frames, repeats, threads, json_out):
    """Time each pipeline stage per frame: median, p99, FPS and CPU time."""
    from .bench import bench_json, format_bench, run_bench

    writable_output(json_out, "--json-out")
    loaded = load_mission(mission_path)
    import os

    results = run_bench(loaded, frames, repeats, threads)
    click.echo(f"{os.cpu_count()} CPU cores; {frames} frames x {repeats} passes; camera {loaded.camera.image_size[0]}x"
               f"{loaded.camera.image_size[1]}")
    click.echo(format_bench(results))
    if json_out:
        with open(json_out, "w") as f:
            f.write(bench_json(results))
        click.echo(f"wrote {json_out}")


if __name__ == "__main__":
    main()


@main.command("safety-study")
@click.option("--mission", "mission_path", default="missions/demo.yaml", show_default=True, type=click.Path(dir_okay=False))
@click.option("--runs", default=50, show_default=True, type=click.IntRange(1, 100000), help="randomized scenarios to fly")
@click.option("--seed", default=0, show_default=True, type=click.IntRange(0, 2**32 - 1), help="seed of the randomization")
@click.option("--detector", type=click.Choice(["ground_truth", "model"]), default="ground_truth", show_default=True,
              help="the simulator's ground-truth detector (the safety logic) or the shipped model")
@click.option("--json-out", type=click.Path(dir_okay=False), default=None, help="also write the rows as JSON")
@click.pass_context
def safety_study(ctx, mission_path, runs, seed, detector, json_out):
    """Fly seeded random safety scenarios (clear pads, people crossing or staying, cars and
    people beside the pad, boxes dropped on it) and print one table."""
    _setup_logging("error" if ctx.obj["log_level"] == "warning" else ctx.obj["log_level"])
    from pathlib import Path

    from tqdm import tqdm

    from sitl.safety_study import format_table, run_study, write_json

    writable_output(json_out, "--json-out")
    load_mission(mission_path)
    bar = tqdm(total=runs, desc="safety study", unit="run", file=sys.stderr)

    def progress(row):
        bar.update(1)
        bar.set_postfix_str(f"{row['case']}: {row['outcome']}")

    rows = run_study(Path(mission_path), runs, seed, detector, progress)
    bar.close()
    click.echo(format_table(rows))
    if json_out:
        write_json(rows, Path(json_out))
        click.echo(f"wrote {json_out}")


@main.command()
@click.option("--out", type=click.Path(dir_okay=False), default=None, help="write here instead of printing")
def reference(out):
    """Print (or write) the configuration reference, generated from the schema."""
    from .reference import reference_markdown

    writable_output(out, "--out")
    text = reference_markdown()
    if out:
        from pathlib import Path

        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(text)
        click.echo(f"wrote {out}")
    else:
        click.echo(text, nl=False)


@main.command()
@click.argument("source", type=click.Path(exists=True))
@click.option("--mission", "mission_path", required=True, type=click.Path(dir_okay=False),
              help="mission YAML (its pad, camera calibration and safety settings)")
@click.option("--out", "out_dir", default=None, type=click.Path(file_okay=False),
              help="output folder (default: SOURCE's folder / replay)")
@click.option("--no-obstacles", is_flag=True, help="skip the obstacle detector")
def replay(source, mission_path, out_dir, no_obstacles):
    """Run the perception on a recorded video or image folder: annotated video + per-frame CSV."""
    from pathlib import Path

    from tqdm import tqdm

    from .daemon import make_obstacle_detector
    from .replay import frame_count, replay as run_replay

    source = Path(source)
    out = Path(out_dir) if out_dir else (source if source.is_dir() else source.parent) / "replay"
    writable_output(str(out), "--out", is_folder=True)
    try:
        loaded = load_mission(mission_path)
        detector = None
        if not no_obstacles and loaded.mission.safety.obstacles.source == "model":
            detector = make_obstacle_detector(loaded)
        bar = tqdm(total=frame_count(source), desc="replay", unit="frame", file=sys.stderr)
        summary = run_replay(source, loaded, out, detector, progress=lambda row: bar.update(1))
        bar.close()
    except CompanionError as exc:
        _fail(exc)
    click.echo(f"{summary['frames']} frames, pad found in {summary['pad_found']}, hold alerts in "
               f"{summary['alert_frames']}; wrote {summary['video']} and {summary['csv']}")


@main.command("make-dataset")
@click.option("--task", type=click.Choice(["pattern", "drone"]), default="pattern", show_default=True,
              help="pattern: the landing pad's scenes; drone: multirotors against the sky (the ground observer)")
@click.option("--split", type=click.Choice(["train", "test"]), default="train", show_default=True,
              help="train: the training conditions; test: the held-out set (another seed, harder conditions)")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="default: the shipped model's training folder (pattern: its last stage's, data/pattern_train_seed4; "
                   "the earlier stages train on --seed 1 --images 8000 --out data/pattern_train), or data/<task>_test")
@click.option("--images", type=click.IntRange(1, 10**7), default=None, help="default: the experiment's count")
@click.option("--seed", type=click.IntRange(0, 2**32 - 1), default=None, help="default: the split's seed")
def make_dataset(task, split, out_dir, images, seed):
    """Render synthetic scenes with COCO labels: the pattern pad (copy-paste, the A-YOLOX paper's §3.1) or
    drones against the sky (320 px windows of the ground camera's frame; test: whole 1280x960 frames)."""
    import functools
    from pathlib import Path

    from .training import experiment as E

    if task == "drone":
        from .training import sky
        from .training.drone_synthetic import write_dataset

        exp = E.EXPERIMENTS[E.DRONE_EXPERIMENTS[0]]
        train_set = (exp.data_dir, exp.train_images, exp.train_seed, functools.partial(write_dataset, conditions=sky.TRAIN))
        test_set = (E.DRONE_TEST_DIR, E.DRONE_TEST_IMAGES, E.DRONE_TEST_SEED,
                    functools.partial(write_dataset, conditions=sky.HARD, full_frame=True))
    else:
        from .training.synthetic import HARD_CONDITIONS, TRAIN_CONDITIONS, write_dataset

        exp = E.EXPERIMENTS["ayolox"]
        train_set = (exp.data_dir, exp.train_images, exp.train_seed, functools.partial(write_dataset, conditions=TRAIN_CONDITIONS))
        test_set = (E.TEST_DIR, E.TEST_IMAGES, E.TEST_SEED, functools.partial(write_dataset, conditions=HARD_CONDITIONS))
    default_dir, default_images, default_seed, write = train_set if split == "train" else test_set
    out = Path(out_dir) if out_dir else default_dir
    path = write(out, images or default_images, default_seed if seed is None else seed)
    click.echo(f"wrote {path}")


@main.command()
@click.option("--exp", "exp_name", default="ayolox", show_default=True, help="experiment (companion/training/experiment.py)")
@click.option("--epochs", type=click.IntRange(1, 100000), default=None, help="override the experiment's epochs (quick trials)")
@click.option("--threads", type=click.IntRange(1, 64), default=None, help="torch threads (default: the experiment's)")
@click.option("--resume", is_flag=True, help="continue an interrupted run of the same recipe from its last epoch's checkpoint")
def train(exp_name, epochs, threads, resume):
    """Train a detector on CPU and export ONNX (needs the `train` extra: torch): the pattern pad's
    (ayolox, ablation-*) or the ground observer's drone detector (drone-silu, drone-relu, drone-ghost)."""
    import dataclasses

    from .training.experiment import EXPERIMENTS

    if exp_name not in EXPERIMENTS:
        click.echo(f"error: unknown experiment {exp_name!r} (known: {', '.join(EXPERIMENTS)})", err=True)
        sys.exit(2)
    try:
        from .training.trainer import ResumeError, train as run_training
    except ImportError as exc:
        click.echo(f"error: training needs torch: pip install -e '.[train]' ({exc})", err=True)
        sys.exit(2)
    exp = EXPERIMENTS[exp_name]
    if epochs is not None:
        exp = dataclasses.replace(exp, epochs=epochs)
    if threads is not None:
        exp = dataclasses.replace(exp, threads=threads)
    try:
        summary = run_training(exp, resume=resume)
    except ResumeError as exc:
        click.echo(f"error: {exc}", err=True)  # the checkpoint named, and why it cannot be used
        sys.exit(2)
    click.echo(f"wrote {exp.output} ({summary['parameters']} parameters, {summary['training_minutes']} min)")


@main.command("eval")
@click.option("--task", type=click.Choice(["pattern", "drone"]), default="pattern", show_default=True,
              help="pattern: the pad detectors (the A-YOLOX paper's Tables 4-5); drone: the ground observer's "
                   "detector variants and their INT8 models (the Ghost-YOLOv11n paper's Table 3)")
@click.option("--model", "models", multiple=True, type=click.Path(dir_okay=False),
              help="ONNX model(s); default: the task's shipped models (pattern: A-YOLOX and its no-CBAM baseline)")
@click.option("--test-dir", type=click.Path(file_okay=False), default=None, help="COCO test set; default: data/pattern_test "
              "or data/drone_test (rendered first if missing)")
@click.option("--threads", default=2, show_default=True, type=click.IntRange(1, 64), help="onnxruntime intra-op threads")
@click.option("--json-out", type=click.Path(dir_okay=False), default=None, help="also write the figures as JSON")
@click.option("--score", type=click.FloatRange(0, 1, min_open=True, max_open=True), default=0.3, show_default=True,
              help="drone task: the operating score threshold for P, R and F1 (mAP uses the whole curve)")
@click.option("--input-size", type=click.IntRange(64, 1280), default=None,
              help="pattern task: the network input the 320 px test scenes are letterboxed into; default: each "
                   "model's training input (from the JSON beside it; 320 without one). drone task: the input of "
                   "both test sets; default: 1280 for the synthetic 1280x960 frames, the observer's operating "
                   "input for the real ones")
def evaluate_models(task, models, test_dir, threads, json_out, score, input_size):
    """COCO metrics of the detector(s) on the held-out synthetic test set, and latency."""
    import dataclasses
    from pathlib import Path

    writable_output(json_out, "--json-out")
    if input_size is not None and input_size % 32:  # before any test set is rendered
        click.echo(f"error: --input-size {input_size}: must be a multiple of 32 (the network's largest stride)", err=True)
        sys.exit(2)
    try:
        rows = _evaluate_task(task, models, test_dir, threads, score, input_size)
    except CompanionError as exc:
        _fail(exc)
    if json_out:
        Path(json_out).write_text(json.dumps([dataclasses.asdict(r) for r in rows], indent=1, default=str))


def _evaluate_task(task, models, test_dir, threads, score, input_size):
    from pathlib import Path

    from .files import check_coco_annotations
    from .training.evaluation import PAD_NMS_IOU, evaluate, format_table
    from .training.experiment import EXPERIMENTS, STAGES, TEST_DIR, TEST_IMAGES, TEST_SEED
    from .training.synthetic import HARD_CONDITIONS, write_dataset

    if task == "drone":
        return _evaluate_drone_models(models, test_dir, threads, score, input_size)
    test = Path(test_dir) if test_dir else TEST_DIR
    if not (test / "annotations.json").is_file():
        if test_dir:
            click.echo(f"error: {test / 'annotations.json'}: no COCO test set there", err=True)
            sys.exit(2)
        write_dataset(test, TEST_IMAGES, TEST_SEED, HARD_CONDITIONS)
    check_coco_annotations(test / "annotations.json")
    if models:
        named = [(Path(m).stem, Path(m)) for m in models]
        _require_files([p for _, p in named])
    else:
        pattern = [e for e in EXPERIMENTS.values() if e.task == "pattern" and e.name not in STAGES]
        named = [(e.name, e.output) for e in pattern if e.output.is_file()]
        for e in pattern:
            if not e.output.is_file():
                click.echo(f"note: {e.output} not built yet (companion train --exp {e.name}); left out", err=True)
        if not named:
            click.echo("error: no pad model built", err=True)
            sys.exit(2)
    rows = [evaluate(n, p, test, input_size=input_size, threads=threads) for n, p in named]
    click.echo(f"test set: {test} (held-out seed, harder conditions; 320 px scenes letterboxed into each model's "
               f"input); detections with NMS at IoU {PAD_NMS_IOU}, as the product's pad detector runs it; GFLOPs at "
               f"that input; latency: median per 640x480 frame, {threads} threads")
    click.echo(format_table(rows))
    return rows


def _require_files(paths) -> None:
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        click.echo(f"error: model file not found: {', '.join(missing)}", err=True)
        sys.exit(2)


def _evaluate_drone_models(models, test_dir, threads, score, input_size=None):
    """`companion eval --task drone`: the layout of the Ghost-YOLOv11n paper's Table 3, float variants and INT8 models."""
    from pathlib import Path

    from .files import check_coco_annotations
    from .training import experiment as E, sky
    from .training.drone_synthetic import CLASSES, FRAME, write_dataset
    from .training.evaluation import evaluate_drone, format_drone_table

    test = Path(test_dir) if test_dir else E.DRONE_TEST_DIR
    if not (test / "annotations.json").is_file():
        if test_dir:
            click.echo(f"error: {test / 'annotations.json'}: no COCO test set there", err=True)
            sys.exit(2)
        write_dataset(test, E.DRONE_TEST_IMAGES, E.DRONE_TEST_SEED, sky.HARD, full_frame=True)
    check_coco_annotations(test / "annotations.json")
    if models:
        named = [(Path(m).stem, Path(m)) for m in models]
        _require_files([p for _, p in named])
    else:
        named = []
        for e in (E.EXPERIMENTS[n] for n in E.DRONE_EXPERIMENTS):
            if not e.output.is_file():
                click.echo(f"note: {e.output} not built yet (companion train --exp {e.name}); left out", err=True)
                continue
            named.append((e.name, e.output))
            if e.quantized and e.quantized.is_file():
                named.append((f"{e.name}-int8", e.quantized))
        if not named:
            click.echo("error: no drone model built (companion train --exp drone-ghost)", err=True)
            sys.exit(2)
    synthetic_input = input_size or E.DRONE_INPUT
    rows = [evaluate_drone(n, p, test, synthetic_input, FRAME, CLASSES, threads, score=score) for n, p in named]
    click.echo(f"test set: {test} ({len(json.loads((test / 'annotations.json').read_text())['images'])} held-out "
               f"{FRAME[0]}x{FRAME[1]} frames, seed {E.DRONE_TEST_SEED}, harder sky: sky.HARD)")
    click.echo(format_drone_table(rows, FRAME, synthetic_input, threads, score))
    if test_dir:
        return rows
    real = _evaluate_drone_real(named, input_size, threads)
    return [*rows, *real]


def _evaluate_drone_real(named, input_size, threads):
    """The real validation split and its drone-free copy: each model at the observer's operating
    score, the shipped one (else the first) also at the scores around it."""
    from .config import DroneDetectorConfig
    from .training import experiment as E
    from .training.drone_real import ensure_split
    from .training.evaluation import REAL_SCORE_SWEEP, evaluate_drone_real, format_drone_real_table

    split = ensure_split(E.DRONE_REAL_DATA, E.DRONE_TEST_DIR.parent)
    operating = DroneDetectorConfig()
    size = input_size or operating.input_size
    rows = []
    swept = next((n for n, _ in named if n == E.DRONE_SHIPPED), named[0][0])  # the shipped model, else the first
    for n, p in named:
        scores = REAL_SCORE_SWEEP if n == swept else (operating.score_threshold,)
        rows += evaluate_drone_real(n, p, split.val, split.empty, size, tuple({*scores, operating.score_threshold}), threads)
    click.echo(f"\nreal frames: {split.val} ({split.val_groups} of {split.groups} groups of "
               f"{E.DRONE_REAL_DATA.relative_to(E.REPO)}); the observer's operating point: input {operating.input_size}, "
               f"score {operating.score_threshold}")
    click.echo(format_drone_real_table(rows))
    return rows


@main.command()
@click.option("--exp", "exp_names", multiple=True, help="experiment(s) to quantize; default: the drone detector's three")
def quantize(exp_names):
    """INT8 (QDQ, per-channel, static; onnxruntime) of trained detector(s), for the edge."""
    from .training import experiment as E

    try:
        from .training.quantize import quantize as run_quantize
    except ImportError as exc:
        click.echo(f"error: quantizing needs onnx: pip install -e '.[train]' ({exc})", err=True)
        sys.exit(2)
    names = exp_names or E.DRONE_EXPERIMENTS
    unknown = [n for n in names if n not in E.EXPERIMENTS or E.EXPERIMENTS[n].quantized is None]
    if unknown:
        click.echo(f"error: no INT8 model for {', '.join(unknown)} (known: {', '.join(E.DRONE_EXPERIMENTS)})", err=True)
        sys.exit(2)
    for n in names:
        exp = E.EXPERIMENTS[n]
        try:
            record = run_quantize(exp, f"companion quantize --exp {n}")
        except FileNotFoundError as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(2)
        click.echo(f"wrote {exp.quantized} ({record['seconds']} s; {len(record['float_nodes'])} nodes left in float)")
