import asyncio
from pathlib import Path

import pytest

from companion.config import load_mission
from sitl.run import simulate
from sitl.scenario import load_scenario

REPO = Path(__file__).resolve().parent.parent
DEMO_MISSION = REPO / "missions" / "demo.yaml"


@pytest.fixture(scope="session")
def demo_mission():
    return load_mission(DEMO_MISSION)


def fly(scenario_name: str, mission=None, safety=None, on_started=None, overrides=()):
    """One full simulated landing through MAVSDK against the fake autopilot (the demo mission
    with the scenario's own mission settings, then `overrides`, unless a mission is given)."""
    scenario, path = load_scenario(scenario_name)
    loaded = mission or load_mission(DEMO_MISSION, [*scenario.mission_overrides, *overrides])
    return asyncio.run(simulate(loaded, scenario, path, safety=safety, on_started=on_started))


def load_mission_for(scenario_name: str, overrides=()):
    """The demo mission as `companion sim --scenario NAME --set ...` loads it."""
    scenario, _ = load_scenario(scenario_name)
    return load_mission(DEMO_MISSION, [*scenario.mission_overrides, *overrides])


def with_settings(loaded, **sections):
    """A copy of a loaded mission with some fields of some sections changed."""
    m = loaded.mission
    updates = {name: getattr(m, name).model_copy(update=values) for name, values in sections.items()}
    return loaded.model_copy(update={"mission": m.model_copy(update=updates)})
