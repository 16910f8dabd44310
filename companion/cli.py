"""`companion` command line: thin verbs over the library.

    companion run --mission M --connect URL [--camera SPEC]   land a real vehicle now
    companion sim --mission M [--scenario S] [--json]         the same landing, simulated
"""

from __future__ import annotations

import asyncio
import json
import logging
import sys
import time

import click

from .config import load_mission
from .errors import CompanionError

log = logging.getLogger("companion")


def _setup_logging(level: str, stream=sys.stderr) -> None:
    logging.basicConfig(level=getattr(logging, level.upper()), stream=stream,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    # The landing's own transitions are printed by the phase printer, not twice.
    logging.getLogger("companion.landing").setLevel(logging.WARNING)


def _fail(exc: CompanionError):
    click.echo(f"error: {exc}", err=True)
    sys.exit(exc.exit_code)


class PhasePrinter:
    """Prints each phase as it starts, with the time since the landing began."""

    def __init__(self, stream) -> None:
        self.stream = stream
        self.t0 = time.monotonic()

    def __call__(self, phase, reason: str) -> None:
        click.echo(f"[{time.monotonic() - self.t0:6.1f} s] {phase.value:<15} {reason}", file=self.stream)


@click.group()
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
              help="OpenCV VideoCapture source: device index, file, RTSP URL or GStreamer pipeline")
@click.pass_context
def run(ctx: click.Context, mission_path: str, url: str, camera_spec: str) -> None:
    """Connect to the autopilot and land on the mission's pad now."""
    _setup_logging(ctx.obj["log_level"])
    try:
        loaded = load_mission(mission_path)  # before anything touches the vehicle
    except CompanionError as exc:
        _fail(exc)
    from .daemon import fly_landing
    from .sensors.frames import VideoCaptureSource
    from .vehicle.mavsdk_link import MavsdkLink

    async def go():
        link = MavsdkLink(url, loaded.mission.link)
        try:
            await link.connect()
            return await fly_landing(loaded, link, VideoCaptureSource(camera_spec), on_transition=PhasePrinter(sys.stdout))
        finally:
            await link.close()

    try:
        result = asyncio.run(go())
    except CompanionError as exc:
        _fail(exc)
    click.echo(f"outcome: {result.outcome.value} ({result.reason})")
    sys.exit(0 if result.landed else 1)


@main.command()
@click.option("--mission", "mission_path", default="missions/demo.yaml", show_default=True,
              type=click.Path(dir_okay=False), help="mission YAML")
@click.option("--scenario", "scenario_name", default="calm", show_default=True,
              help="scenario name (sitl/scenarios/NAME.yaml) or a path to a scenario YAML")
@click.option("--json", "as_json", is_flag=True, help="print the outcome as JSON on stdout")
@click.pass_context
def sim(ctx: click.Context, mission_path: str, scenario_name: str, as_json: bool) -> None:
    """Fly the mission against the embedded fake autopilot and simulated camera."""
    _setup_logging(ctx.obj["log_level"])
    from sitl.run import simulate
    from sitl.scenario import load_scenario

    try:
        loaded = load_mission(mission_path)
        scenario, scenario_path = load_scenario(scenario_name)
    except CompanionError as exc:
        _fail(exc)
    out = sys.stderr if as_json else sys.stdout
    click.echo(f"mission {loaded.mission.name} ({mission_path}), scenario {scenario.name}: {scenario.description}", file=out)
    try:
        outcome = asyncio.run(simulate(loaded, scenario, scenario_path, on_transition=PhasePrinter(out)))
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
            click.echo(f"landing error: {err * 100:.1f} cm (north {td['error_north_m'] * 100:+.1f} cm, "
                       f"east {td['error_east_m'] * 100:+.1f} cm), heading error {td['yaw_error_deg']:+.1f} deg")
        else:
            click.echo("landing error: no touchdown")
        click.echo(f"duration: {summary['duration_s']} s, retries: {summary['retries']}, "
                   f"longest setpoint gap in offboard: {summary['autopilot']['max_setpoint_gap_s'] * 1000:.0f} ms")
    sys.exit(0 if outcome.result is not None and outcome.result.landed else 1)


if __name__ == "__main__":
    main()
