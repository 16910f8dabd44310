"""The ground observer node (`observe`, also in simulation) and the pad-ranging table (`ranging`)."""

from __future__ import annotations

import asyncio

import click

from ..config import load_mission
from ..errors import CompanionError, ConfigError
from .common import fail, setup_logging, stop_on_signals


@click.command()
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
    setup_logging(ctx.obj["log_level"])
    from ..config import load_observer

    if scenario_name is not None:
        observe_in_simulation(scenario_name, mission_path, overrides)
        return
    from ..observer.node import ObserverNode
    from ..sensors.frames import VideoCaptureSource
    from ..vehicle.landing_target import url_problem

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
        fail(exc)
    click.echo(f"{node.frames_processed} frames, {len(node.reports)} reports sent")


def observe_in_simulation(scenario_name: str, mission_path: str, overrides: tuple[str, ...]) -> None:
    """`observe --sim`: the node over a scenario's simulated drones; the table of true vs measured heights."""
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


@click.command()
@click.option("--mission", "mission_path", default="missions/demo.yaml", show_default=True,
              type=click.Path(dir_okay=False), help="mission YAML (pad and camera)")
@click.option("--seed", default=0, show_default=True, type=click.IntRange(0, 2**32 - 1), help="random seed of the rendered views")
def ranging(mission_path: str, seed: int) -> None:
    """Print height above the pad by similar triangles and by PnP against simulated truth."""
    from sitl.ranging_study import format_table, ranging_table

    try:
        loaded = load_mission(mission_path)
    except CompanionError as exc:
        fail(exc)
    rows = ranging_table(loaded, seed=seed)
    from ..pads import pad_geometry_of

    click.echo(f"height above pad, {pad_geometry_of(loaded.mission.pad).size_m} m {loaded.mission.pad.type} pad, camera {loaded.camera.image_size[0]}x"
               f"{loaded.camera.image_size[1]} (median of the views in which the pad was found)")
    click.echo(format_table(rows))


# the verbs this module adds to `companion` (companion/cli/__init__.py)
COMMANDS = (observe, ranging)
