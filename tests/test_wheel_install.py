"""The product as an integrator installs it: a wheel (not the checkout), in a fresh venv.

1. `pip install companion-*.whl -c constraints.txt`, the base install of the drone daemon:
   `companion --help` and `companion run --help` work, the daemon's modules import, neither
   scikit-image nor pycocotools is installed, none of the optional packages is imported on that
   path, and the shipped pad and obstacle models load from the wheel's own files.
2. `pip install 'companion-*.whl[sim]'`: a simulated landing (`companion sim`) from a directory
   outside the checkout finds the shipped mission, scenario, configuration and models.

Every command runs in an empty directory, with no PYTHONPATH, so nothing can come from the
checkout; the test asserts where the shipped files were found. It installs the base packages
from pip's configured index (a few tens of seconds when they are cached) and flies one short
landing (about 20 s)."""

import json
import os
import subprocess
import sys
import venv
from pathlib import Path

import pytest

from .conftest import REPO

pytestmark = pytest.mark.sim  # builds the wheel, installs it in a fresh venv and flies a landing

OPTIONAL = ("skimage", "pycocotools", "matplotlib", "PIL", "tqdm", "torch", "onnx", "sitl")  # none imported by the daemon

DAEMON_CHECK = """
import importlib.util, json, sys
from pathlib import Path
import companion.daemon, companion.vehicle.mavsdk_link, companion.pipeline, companion.records
from companion import assets
from companion.config import load_mission
from companion.daemon import make_obstacle_detector, make_pad_detector
pattern = load_mission("missions/pattern.yaml")   # relative: the shipped mission
make_pad_detector(pattern)                         # the shipped pattern-pad model
make_obstacle_detector(load_mission("missions/demo.yaml"))  # the shipped obstacle model and labels
print(json.dumps({
    "assets": str(assets.root()), "mission": str(pattern.path),
    "installed": {m: importlib.util.find_spec(m) is not None for m in ("skimage", "pycocotools")},
    "imported": sorted(m for m in OPTIONAL if m in sys.modules),
}))
""".replace("OPTIONAL", repr(OPTIONAL))


def _run(cmd, cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "COMPANION_ASSETS")}
    out = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout,
                         check=False)
    assert out.returncode == 0, f"{cmd}: exit {out.returncode}\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}"
    return out


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    dist = tmp_path_factory.mktemp("dist")
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", dist, REPO], cwd=dist)
    (whl,) = dist.glob("companion-*.whl")
    return whl


def test_wheel_base_install_then_sim_from_elsewhere(wheel, tmp_path):
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    py, companion = env_dir / "bin" / "python", env_dir / "bin" / "companion"
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    constraints = REPO / "constraints.txt"

    # 1. the base install: what the daemon needs on the drone
    _run([py, "-m", "pip", "install", "-q", wheel, "-c", constraints], cwd=elsewhere)
    assert "run" in _run([companion, "--help"], cwd=elsewhere).stdout
    assert "--connect" in _run([companion, "run", "--help"], cwd=elsewhere).stdout
    found = json.loads(_run([py, "-c", DAEMON_CHECK], cwd=elsewhere).stdout.strip().splitlines()[-1])
    site = str(env_dir.resolve())
    assert found["assets"].startswith(site) and "_assets" in found["assets"], found
    assert found["mission"].startswith(site), found
    assert found["installed"] == {"skimage": False, "pycocotools": False}, found
    assert found["imported"] == [], f"the daemon's path imports optional packages: {found['imported']}"

    # 2. the simulator's extra, then the main command from a directory outside the checkout
    _run([py, "-m", "pip", "install", "-q", f"{wheel}[sim]", "-c", constraints], cwd=elsewhere)
    out = _run([companion, "sim", "--mission", "missions/demo.yaml", "--scenario", "short_calm", "--json"],
               cwd=elsewhere, timeout=300)
    summary = json.loads(out.stdout[out.stdout.index("{"):])
    assert summary["outcome"] == "landed", summary
    assert list((elsewhere / "runs").glob("*-sim-short_calm/summary.json")), "no flight record in the working directory"
