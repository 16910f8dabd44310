"""The landing verbs: fly it (`run`), simulate it (`sim`, `safety-study`, `campaign`), look at a recorded
flight (`replay`, `report`) and time the pipeline (`bench`)."""

from __future__ import annotations

import asyncio
import json
import sys

import click

from ..config import load_mission
from ..errors import CompanionError
from .common import PhasePrinter, fail, setup_logging, stop_on_signals, stopped_cleanly, writable_output


@click.command()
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
    setup_logging(ctx.obj["log_level"])
    from ..daemon import check_side_connections, fly_landing, make_obstacle_detector, make_pad_detector
    from ..vehicle.landing_target import url_problem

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

    from ..records import FlightRecorder, new_run_folder
    from ..vehicle.mavsdk_link import MavsdkLink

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
        fail(exc)
    summary = {"outcome": result.outcome.value, "reason": result.reason, "retries": result.retries,
               "holds": result.holds, "time_per_phase_s": result.time_per_phase(),
               "height_sources": result.height_sources, "perception": result.perception,
               "landing_estimate": result.landing_estimate}
    # A rendered camera knows which pose it drew from, and against a simulator's ground truth
    # where the vehicle really is: that is the landing error to report, not the estimate's.
    truth = getattr(frames, "true_offset_from_pad", lambda: None)()
    if getattr(frames, "pose_source", None):
        summary["camera_pose"] = frames.pose_source
    if truth is not None:
        summary["true_offset_from_pad_m"] = {"horizontal": round(truth[0], 4), "height": round(truth[1], 3)}
    recorder.close(summary)
    where = f"; {truth[0] * 100:.1f} cm from the pad by the simulator's truth" if truth is not None else ""
    click.echo(f"outcome: {result.outcome.value} ({result.reason}){where}; flight record: {recorder.folder}")
    sys.exit(0 if result.landed or stopped_cleanly(result) else 1)


@click.command()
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
    setup_logging(ctx.obj["log_level"])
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

    from ..records import FlightRecorder, new_run_folder

    recorder = FlightRecorder(new_run_folder(Path(record_dir), f"sim-{scenario.name}"))

    async def go():
        return await simulate(loaded, scenario, scenario_path, on_transition=PhasePrinter(out), recorder=recorder,
                              stop_requested=stop_on_signals(),
                              video_path=recorder.folder / "camera.mp4" if record_video else None)

    try:
        outcome = asyncio.run(go())
    except CompanionError as exc:
        fail(exc)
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
    sys.exit(0 if r is not None and (r.landed or stopped_cleanly(r)) else 1)


def _check_simulation_files(loaded, scenario, scenario_path) -> None:
    """The files a simulation will read besides the mission (the scenario's true camera, its
    ground node's configuration, the mission's models), loaded once before anything starts."""
    from ..config import load_camera, load_observer
    from ..daemon import make_obstacle_detector, make_pad_detector

    base = scenario_path.parent
    if scenario.camera.config is not None:
        load_camera((base / scenario.camera.config).resolve())
    if scenario.ground_node is not None:
        load_observer((base / scenario.ground_node.config).resolve(), need_model=scenario.ground_node.detector == "model")
    make_pad_detector(loaded)
    if loaded.mission.safety.obstacles.source != "ground_truth":
        make_obstacle_detector(loaded)


def _frame_source(camera_spec: str, loaded, connect_url: str, render_url: str | None, render_scenario: str | None):
    from ..sensors.frames import VideoCaptureSource

    if camera_spec != "render:mavlink":
        source = VideoCaptureSource(camera_spec, loaded.mission.estimation.camera_latency_s)
        problem = source.probe()  # opened and read once, before the vehicle is touched
        if problem:
            raise click.BadParameter(f"{camera_spec!r}: {problem}", param_hint="--camera")
        return source
    return rendered_frame_source(loaded, connect_url, render_url, render_scenario)


def rendered_frame_source(loaded, connect_url: str, render_url: str | None, render_scenario: str | None):
    """`--camera render:mavlink`: frames the simulator's camera renders from the pose the
    autopilot reports (for PX4 / ArduPilot SITL)."""
    from sitl.mavlink_camera import MavlinkRenderSource
    from sitl.scenario import load_scenario

    from ..vehicle.landing_target import pymavlink_url

    render_url = render_url or pymavlink_url(connect_url)
    if render_url is None:
        raise click.UsageError("--camera render:mavlink needs --render-url for this --connect URL")
    from ..vehicle.landing_target import url_problem

    if url_problem(render_url, "pymavlink"):
        raise click.BadParameter(f"{render_url!r}: {url_problem(render_url, 'pymavlink')}", param_hint="--render-url")
    scenario = load_scenario(render_scenario)[0] if render_scenario else None
    return MavlinkRenderSource(render_url, loaded, scenario)


@click.command()
@click.argument("folder", type=click.Path(file_okay=False))
def report(folder: str) -> None:
    """Rebuild a flight record's report.png from its log."""
    from ..records import write_report

    click.echo(f"wrote {write_report(folder)}")


@click.command()
@click.option("--mission", "mission_path", default="missions/demo.yaml", show_default=True, type=click.Path(dir_okay=False))
@click.option("--frames", default=40, show_default=True, type=click.IntRange(1, 10000),
              help="rendered frames (a descent from 20 m to 1 m)")
@click.option("--repeats", default=3, show_default=True, type=click.IntRange(1, 1000), help="passes over the frames")
@click.option("--threads", default=2, show_default=True, type=click.IntRange(1, 64), help="onnxruntime intra-op threads")
@click.option("--json-out", type=click.Path(dir_okay=False), default=None, help="also write the figures as JSON")
def bench(mission_path, frames, repeats, threads, json_out):
    """Time each pipeline stage per frame: median, p99, FPS and CPU time."""
    from ..bench import bench_json, format_bench, run_bench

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


@click.command("safety-study")
@click.option("--mission", "mission_path", default="missions/demo.yaml", show_default=True, type=click.Path(dir_okay=False))
@click.option("--runs", default=50, show_default=True, type=click.IntRange(1, 100000), help="randomized scenarios to fly")
@click.option("--seed", default=0, show_default=True, type=click.IntRange(0, 2**32 - 1), help="seed of the randomization")
@click.option("--detector", type=click.Choice(["ground_truth", "model", "none"]), default="ground_truth", show_default=True,
              help="the simulator's ground-truth detector (the safety logic), the shipped model, or no class detector "
                   "(the landing-zone check and the occlusion check alone)")
@click.option("--json-out", type=click.Path(dir_okay=False), default=None, help="also write the rows as JSON")
@click.pass_context
def safety_study(ctx, mission_path, runs, seed, detector, json_out):
    """Fly seeded random safety scenarios (clear pads, people crossing or staying, cars and
    people beside the pad, boxes dropped on it) and print one table."""
    setup_logging("error" if ctx.obj["log_level"] == "warning" else ctx.obj["log_level"])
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


@click.command()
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

    from ..daemon import make_obstacle_detector
    from ..replay import frame_count, replay as run_replay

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
        fail(exc)
    click.echo(f"{summary['frames']} frames, pad found in {summary['pad_found']}, hold alerts in "
               f"{summary['alert_frames']}; wrote {summary['video']} and {summary['csv']}")


# the verbs this module adds to `companion` (companion/cli/__init__.py)


@click.command()
@click.option("--spec", "spec_path", required=True, type=click.Path(dir_okay=False), help="campaign spec YAML")
@click.option("--out", "out_dir", default=None, type=click.Path(file_okay=False),
              help="the campaign folder (default: runs/campaign-NAME-SEED)")
@click.option("--workers", default=1, show_default=True, type=click.IntRange(1, 256),
              help="landings flown at once (Ray actors, each on its own share of the cores)")
@click.option("--serial", is_flag=True, help="fly in this process, one after another, without Ray")
@click.option("--address", default=None, help="a Ray cluster's address (default: a local Ray instance)")
@click.option("--landings", default=None, type=click.IntRange(1, 100000), help="fly only the first N of the spec's landings")
@click.pass_context
def campaign(ctx, spec_path, out_dir, workers, serial, address, landings):
    """Fly a randomized campaign of simulated landings (conditions and faults drawn from a spec),
    write its results table, summary and plots, and exit 1 if any landing was unsafe."""
    setup_logging("error" if ctx.obj["log_level"] == "warning" else ctx.obj["log_level"])
    from pathlib import Path

    from tqdm import tqdm

    from sitl.campaign import format_summary, load_campaign, run_on_ray, run_serial, write_results, write_rows

    if serial and (address or workers > 1):
        raise click.UsageError("--serial flies one landing at a time, in this process: leave out --workers and --address")
    loaded = load_campaign(spec_path)
    spec = loaded.spec
    folder = Path(out_dir or f"runs/campaign-{spec.name}-{spec.seed}")
    writable_output(str(folder), "--out", is_folder=True)
    if not serial:
        import ray  # noqa: F401  (the extra's absence is said before anything flies)
    folder.mkdir(parents=True, exist_ok=True)
    indices = list(range(landings or spec.landings))
    rows: list[dict] = []
    bar = tqdm(total=len(indices), desc=f"campaign {spec.name}", unit="landing", file=sys.stderr)

    def on_row(row: dict) -> None:
        rows.append(row)
        write_rows(rows, folder)  # what has flown is kept if the campaign is stopped
        bar.update(1)
        bad = sum(bool(r["unsafe"]) for r in rows)
        bar.set_postfix_str(f"{row['mission']}: {row['outcome']}; unsafe {bad}")

    try:
        if serial:
            run_serial(loaded, indices, on_row)
        else:
            run_on_ray(loaded, indices, on_row, workers, address)
    except KeyboardInterrupt:
        click.echo(f"stopped after {len(rows)} of {len(indices)} landings", err=True)
    finally:
        bar.close()
    if not rows:
        raise click.ClickException("no landing flew")
    summary = write_results(loaded, rows, folder)
    click.echo(format_summary(spec, summary))
    click.echo(f"wrote {folder}")
    ctx.exit(1 if summary["unsafe_total"] else 0)

COMMANDS = (run, sim, replay, report, bench, safety_study, campaign)
