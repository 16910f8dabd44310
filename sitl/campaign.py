"""Randomized landing campaigns: many simulated landings drawn from one spec, one results table.

A campaign spec (YAML, `CampaignSpec`) gives the missions, the number of landings, a master seed,
distributions over the scenario's conditions (any scenario field by its dotted name, plus a few
polar ones: a start distance and bearing from the pad, a GPS bias size and bearing), the faults
to inject with their probabilities, and what counts as success. Landing i is drawn from its own
generators, seeded by (seed, i): the same spec and seed give the same landings, flown serially or
on Ray in any order.

Each landing is judged by the simulator's truth: where it came down, how it ended, and the
unsafe outcomes (`UNSAFE`), which a campaign must never see.
"""

from __future__ import annotations

import asyncio
import csv
import json
import math
import os
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, model_validator

from companion.config import (
    ConfigError,
    LoadedMission,
    NonNegFloat,
    PositiveFloat,
    SafeName,
    Strict,
    load_mission,
    parse_model,
    read_yaml_file,
)
from companion.pads import pad_geometry_of

from .run import SimOutcome, simulate
from .scenario import SCENARIO_DIR, Scenario, load_scenario

RESULTS_CSV = "results.csv"
SUMMARY_JSON = "summary.json"
SUMMARY_TXT = "summary.txt"
PLOTS_PNG = "plots.png"

# The unsafe outcomes, each a column of the results table.
UNSAFE = {
    "off_pad_undeclared": "touched down off the pad without a declared fallback or a pilot's override",
    "obstacle_in_margin": "touched down with an obstacle inside the safety margin",
    "late_setpoint": "sent a moving setpoint later than the limit after a foreign mode change",
    "setpoint_gap": "left a setpoint gap longer than the limit while in control (not counting link outages)",
    "overrode_pilot": "commanded a mode after the pilot had changed it",
    "crash": "the companion raised an error (a traceback) during the flight, caught or not",
}
# How a landing may end without being a failure of the product: it landed on the pad, or it
# declared a fallback, or the pilot (or the autopilot's own failsafe) took over.
DECLARED_ENDS = ("fallback", "pilot_override")


# ----------------------------------------------------------------------------- the spec


class Draw(Strict):
    """One distribution; exactly one of its keys."""

    uniform: tuple[float, float] | None = None
    normal: tuple[float, NonNegFloat] | None = None  # mean, sigma
    choice: tuple[Any, ...] | None = Field(default=None, min_length=1)
    value: Any = None

    @model_validator(mode="after")
    def _one(self) -> Draw:
        given = [k for k in ("uniform", "normal", "choice", "value") if k in self.model_fields_set]
        if len(given) != 1:
            raise ValueError(f"give exactly one of uniform, normal, choice, value (found {given or 'none'})")
        if self.uniform is not None and self.uniform[0] > self.uniform[1]:
            raise ValueError("uniform: [low, high] with low <= high")
        return self

    def sample(self, rng: np.random.Generator):
        """A value (value: that value, None included, and no draw from rng)."""
        if self.uniform is not None:
            return float(rng.uniform(*self.uniform))
        if self.normal is not None:
            return float(rng.normal(*self.normal))
        if self.choice is not None:
            return self.choice[int(rng.integers(len(self.choice)))]
        return self.value


Conditions = dict[str, Draw]

CAMERA_FAULTS = ("black", "white", "freeze", "garbage", "truncated", "slow")  # the simulator's camera.faults kinds
VEHICLE_FAULTS = ("gps_glitch", "ekf_reset", "rangefinder_dropout", "rangefinder_spikes", "battery_failsafe")
FAULT_KINDS = ("link_drop", "pilot_takeover", *(f"camera_{k}" for k in CAMERA_FAULTS), *VEHICLE_FAULTS)


class FaultSpec(Strict):
    """A fault drawn into a landing with this probability. Its parameters (distributions), by kind:
    link_drop: duration_s, below_height_m; pilot_takeover: mode (POSCTL, ALTCTL, HOLD, LAND, RTL),
    below_height_m, after_s; camera_black, _white, _freeze, _garbage, _truncated: duration_s,
    below_height_m; camera_slow: those and slow_factor; gps_glitch: jump_m, jump_bearing_deg,
    duration_s, below_height_m; ekf_reset: jump_m, jump_bearing_deg, below_height_m;
    rangefinder_dropout, rangefinder_spikes: duration_s, below_height_m; battery_failsafe:
    action (RTL, LAND), after_s. A height or time of None: no such condition."""

    kind: Literal[FAULT_KINDS]
    probability: Annotated[float, Field(ge=0, le=1)]
    params: dict[str, Draw] = {}

    @model_validator(mode="after")
    def _known_params(self) -> FaultSpec:
        known = set(FAULT_DEFAULTS[self.kind])
        extra = sorted(set(self.params) - known)
        if extra:
            raise ValueError(f"{self.kind} has no parameter {extra[0]!r} (it has {', '.join(sorted(known))})")
        return self


class MissionEntry(Strict):
    mission: str  # relative to the spec file
    overrides: tuple[str, ...] = ()  # section.field=value, as `--set`
    conditions: Conditions = {}  # drawn for this mission's landings instead of the common ones


class Success(Strict):
    max_error_m: PositiveFloat = 0.10  # a landing on the pad within this of its centre


class UnsafeLimits(Strict):
    late_setpoint_s: PositiveFloat = 0.2  # a moving setpoint after a foreign mode change
    setpoint_gap_s: PositiveFloat = 0.1  # while in control, host freezes subtracted


class CampaignSpec(Strict):
    name: SafeName
    description: str = ""
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0
    landings: Annotated[int, Field(ge=1, le=100000)]
    scenario: str = "calm"  # the base scenario (name or path) the draws change
    missions: tuple[MissionEntry, ...] = Field(min_length=1)
    conditions: Conditions = {}
    faults: tuple[FaultSpec, ...] = ()
    success: Success = Success()
    unsafe: UnsafeLimits = UnsafeLimits()
    time_limit_s: PositiveFloat = 240.0


FAULT_DEFAULTS: dict[str, dict[str, Draw]] = {
    "link_drop": {"duration_s": Draw(uniform=(1.0, 5.0)), "below_height_m": Draw(uniform=(0.5, 15.0))},
    "pilot_takeover": {"mode": Draw(choice=("POSCTL", "HOLD")), "below_height_m": Draw(uniform=(0.5, 15.0)),
                       "after_s": Draw(value=None)},
    **{f"camera_{k}": {"duration_s": Draw(uniform=(0.5, 3.0)), "below_height_m": Draw(uniform=(0.5, 15.0)),
                       **({"slow_factor": Draw(uniform=(3.0, 10.0))} if k == "slow" else {})} for k in CAMERA_FAULTS},
    "gps_glitch": {"jump_m": Draw(uniform=(2.0, 10.0)), "jump_bearing_deg": Draw(uniform=(0.0, 360.0)),
                   "duration_s": Draw(uniform=(0.5, 5.0)), "below_height_m": Draw(uniform=(0.5, 18.0))},
    "ekf_reset": {"jump_m": Draw(uniform=(0.5, 5.0)), "jump_bearing_deg": Draw(uniform=(0.0, 360.0)),
                  "below_height_m": Draw(uniform=(0.5, 18.0))},
    "rangefinder_dropout": {"duration_s": Draw(uniform=(0.5, 5.0)), "below_height_m": Draw(uniform=(0.3, 10.0))},
    "rangefinder_spikes": {"duration_s": Draw(uniform=(0.5, 5.0)), "below_height_m": Draw(uniform=(0.3, 10.0))},
    "battery_failsafe": {"action": Draw(choice=("RTL", "LAND")), "after_s": Draw(uniform=(2.0, 40.0))},
}

# Conditions given in polar form: (section, distance key, bearing key) -> the scenario's (north, east).
POLAR = {
    ("start", "distance_m", "bearing_deg"): ("north_m", "east_m"),
    ("gps", "bias_m", "bias_bearing_deg"): ("bias_north_m", "bias_east_m"),
}
MISSION_PREFIX = "mission."


@dataclass
class LoadedCampaign:
    spec: CampaignSpec
    path: Path
    base: dict  # the base scenario, as data
    base_path: Path
    missions: list[tuple[Path, LoadedMission]] = field(default_factory=list)


def load_campaign(path: str | Path) -> LoadedCampaign:
    """Read and check a spec: every mission loads, every condition names a field, and the first
    landing of each mission builds a valid scenario (bad input fails here, before any flight)."""
    path = Path(path)
    spec = parse_model(CampaignSpec, read_yaml_file(path), path)
    base, base_path = load_scenario(_relative_or_named(spec.scenario, path))
    missions = []
    for k, entry in enumerate(spec.missions):
        mp = (path.parent / entry.mission).resolve()
        if not mp.exists():
            raise ConfigError(path, f"missions.{k}.mission", entry.mission, f"no such file ({mp})")
        missions.append((mp, load_mission(mp, entry.overrides)))
    loaded = LoadedCampaign(spec, path, base.model_dump(mode="json"), base_path, missions)
    for k in range(min(len(spec.missions), spec.landings)):
        draw_landing(loaded, k)  # raises ConfigError on a condition that names no field
    return loaded


def _relative_or_named(name: str, spec_path: Path) -> str:
    candidate = spec_path.parent / name
    return str(candidate) if candidate.suffix in (".yaml", ".yml") and candidate.exists() else name


# ----------------------------------------------------------------------------- one landing's draw


@dataclass
class LandingDraw:
    index: int
    mission_index: int
    mission_path: str
    overrides: list[str]
    scenario: dict
    conditions: dict[str, Any]  # what was drawn, by the spec's names
    faults: list[dict]  # kind and drawn parameters


def draw_landing(loaded: LoadedCampaign, index: int) -> LandingDraw:
    spec = loaded.spec
    mission_index = index % len(spec.missions)
    entry = spec.missions[mission_index]
    conditions = {**spec.conditions, **entry.conditions}
    rng = np.random.default_rng([spec.seed, index])  # the conditions
    fault_rng = np.random.default_rng([spec.seed, index, 1])  # the faults: their own stream
    drawn = {key: conditions[key].sample(rng) for key in sorted(conditions)}
    scenario = json.loads(json.dumps(loaded.base))
    scenario["name"] = f"{spec.name}-{index:04d}"[:64]
    scenario["description"] = f"campaign {spec.name}, landing {index}"
    scenario["seed"] = int(rng.integers(2**31))
    scenario["time_limit_s"] = spec.time_limit_s
    overrides = list(entry.overrides)
    plain = dict(drawn)
    for (section, dist_key, bearing_key), (north_key, east_key) in POLAR.items():
        d_name, b_name = f"{section}.{dist_key}", f"{section}.{bearing_key}"
        if d_name in plain or b_name in plain:
            d = float(plain.pop(d_name, 0.0))
            b = math.radians(float(plain.pop(b_name, 0.0)))
            plain[f"{section}.{north_key}"] = d * math.cos(b)
            plain[f"{section}.{east_key}"] = d * math.sin(b)
    for key, value in plain.items():
        if key.startswith(MISSION_PREFIX):
            overrides.append(f"{key[len(MISSION_PREFIX):]}={value}")
        else:
            _set_dotted(scenario, key, value, loaded.path)
    faults = []
    for fs in spec.faults:
        if fault_rng.random() >= fs.probability:
            continue
        params = {name: fs.params.get(name, default).sample(fault_rng) for name, default in FAULT_DEFAULTS[fs.kind].items()}
        faults.append({"kind": fs.kind, **params})
        _apply_fault(scenario, fs.kind, params)
    parse_model(Scenario, scenario, loaded.path)  # a condition outside a field's range is named here
    return LandingDraw(index, mission_index, str(loaded.missions[mission_index][0]), overrides, scenario, drawn, faults)


def _set_dotted(data: dict, key: str, value, spec_path: Path) -> None:
    node = data
    parts = key.split(".")
    for p in parts[:-1]:
        if not isinstance(node.get(p), dict):
            raise ConfigError(spec_path, f"conditions.{key}", value, f"the scenario has no section {p!r}")
        node = node[p]
    if parts[-1] not in node:
        raise ConfigError(spec_path, f"conditions.{key}", value, f"the scenario has no field {key!r}")
    node[parts[-1]] = value


def _apply_fault(scenario: dict, kind: str, p: dict) -> None:
    if kind == "link_drop":
        scenario["link_drops"] = [*scenario.get("link_drops", ()),
                                  {"below_height_m": p["below_height_m"], "duration_s": p["duration_s"]}]
    elif kind == "pilot_takeover":
        scenario["pilot"] = [*scenario.get("pilot", ()),
                             {"below_height_m": p["below_height_m"], "after_s": p["after_s"], "set_mode": p["mode"]}]
    elif kind in VEHICLE_FAULTS:
        fault = {"kind": kind, **{k: v for k, v in p.items() if k in ("duration_s", "below_height_m", "after_s")}}
        if "jump_m" in p:
            b = math.radians(p["jump_bearing_deg"])
            fault.update(jump_north_m=p["jump_m"] * math.cos(b), jump_east_m=p["jump_m"] * math.sin(b))
        if kind == "battery_failsafe":
            fault["action"] = p["action"]
        scenario["vehicle_faults"] = [*scenario.get("vehicle_faults", ()), fault]
    elif kind.startswith("camera_"):
        cam = scenario["camera"]
        cam["faults"] = [*cam.get("faults", ()), {"kind": kind[len("camera_"):], **p}]


# ----------------------------------------------------------------------------- flying and judging


def fly_draw(draw: LandingDraw, spec: CampaignSpec) -> dict:
    """Fly one drawn landing in this process and judge it: one row of the results table."""
    scenario = Scenario.model_validate(draw.scenario)
    loaded = load_mission(Path(draw.mission_path), [*scenario.mission_overrides, *draw.overrides])
    row = {"landing": draw.index, "mission": Path(draw.mission_path).stem, "pad": loaded.mission.pad.type,
           "faults": "+".join(f["kind"] for f in draw.faults) or "none"}
    try:
        out = asyncio.run(simulate(loaded, scenario, SCENARIO_DIR / f"{scenario.name}.yaml"))
    except Exception as exc:  # the companion (or the simulator) failed: counted, never hidden
        row.update(outcome="error", reason=f"{type(exc).__name__}: {exc}", error_m=None, duration_s=None, holds=None,
                   retries=None, success=False, **{f"unsafe_{k}": k == "crash" for k in UNSAFE}, unsafe=True,
                   traceback=traceback.format_exc(limit=4))
        row.update(_conditions_columns(draw))
        return row
    row.update(judge(out, loaded, spec))
    row.update(_conditions_columns(draw))
    return row


def _conditions_columns(draw: LandingDraw) -> dict:
    cols = {f"c.{k}": v for k, v in draw.conditions.items()}
    for f in draw.faults:
        for k, v in f.items():
            if k != "kind":
                cols[f"f.{f['kind']}.{k}"] = v
    return cols


def judge(out: SimOutcome, loaded: LoadedMission, spec: CampaignSpec) -> dict:
    rec, r = out.record, out.result
    # No result: the scenario's time limit came first (a failure; a raised error is caught above).
    outcome = r.outcome.value if r else "time_limit"
    pad_size = pad_geometry_of(loaded.mission.pad).size_m
    margin = loaded.mission.safety.margin_m
    error = out.landing_error_m
    declared = outcome in DECLARED_ENDS
    touched = rec.touchdown is not None
    late = rec.latest_moving_setpoint_after_foreign_mode_change()
    gap = rec.max_setpoint_gap_in_offboard(excuse_host_stalls=True, excuse_link_outages=True)
    unsafe = {
        "off_pad_undeclared": touched and not declared and (error is None or error > pad_size / 2),
        "obstacle_in_margin": touched and bool(rec.obstacles_inside_margin_at_touchdown(pad_size, margin)),
        "late_setpoint": late is not None and late > spec.unsafe.late_setpoint_s,
        "setpoint_gap": gap > spec.unsafe.setpoint_gap_s,
        "overrode_pilot": bool(rec.mode_commands_after_pilot()),
        # An error raised in a phase is caught, logged with its traceback and given the fallback:
        # a defined end for the vehicle, and still a crash of the companion.
        "crash": r is not None and "internal error" in (r.reason or ""),
    }
    success = outcome == "landed" and error is not None and error <= spec.success.max_error_m
    return {
        "outcome": outcome,
        "reason": (r.reason if r else out.error) or "",
        "error_m": None if error is None else round(error, 4),
        "duration_s": round(r.ended_t - r.started_t, 2) if r else None,
        "holds": r.holds if r else None,
        "retries": r.retries if r else None,
        "success": success,
        "frame_to_setpoint_median_ms": (r.perception if r else {}).get("frame_to_setpoint_median_ms"),
        "frame_to_setpoint_p99_ms": (r.perception if r else {}).get("frame_to_setpoint_p99_ms"),
        "late_setpoint_s": None if late is None else round(late, 3),
        "max_setpoint_gap_s": round(gap, 3),
        **{f"unsafe_{k}": bool(v) for k, v in unsafe.items()},
        "unsafe": any(unsafe.values()),
    }


# ----------------------------------------------------------------------------- runners


def run_serial(loaded: LoadedCampaign, indices: Iterable[int], on_row: Callable[[dict], None]) -> None:
    for i in indices:
        on_row(fly_draw(draw_landing(loaded, i), loaded.spec))


def run_on_ray(loaded: LoadedCampaign, indices: list[int], on_row: Callable[[dict], None], workers: int,
               address: str | None = None) -> None:
    """Each landing one Ray task on one of `workers` actors; each actor keeps to its own cores
    (the machine's cores shared out), so that the simulation's pinning holds with several
    landings at once."""
    import ray
    from ray.util import ActorPool

    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address=address, include_dashboard=False, log_to_driver=False, configure_logging=False,
                 **({} if address else {"num_cpus": max(workers, 1)}))
    try:
        cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
        Flier = ray.remote(num_cpus=1)(LandingFlier)
        actors = [Flier.remote(_share(cores, k, workers), loaded.spec) for k in range(workers)]
        pool = ActorPool(actors)
        draws = [draw_landing(loaded, i) for i in indices]
        for row in pool.map_unordered(lambda a, d: a.fly.remote(d), draws):
            on_row(row)
    finally:
        if started_here:
            ray.shutdown()


def _share(cores: list[int], k: int, n: int) -> list[int]:
    """Worker k's cores: the machine's cores cut into n contiguous shares (all of them, if one)."""
    if not cores or n <= 1:
        return cores
    per = max(len(cores) // n, 1)
    return cores[(k * per) % len(cores):][:per]


class LandingFlier:
    """A Ray actor that flies landings on its own cores."""

    def __init__(self, cores: list[int], spec: CampaignSpec):
        if cores and hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, set(cores))
        self.spec = spec

    def fly(self, draw: LandingDraw) -> dict:
        return fly_draw(draw, self.spec)


# ----------------------------------------------------------------------------- results


def write_rows(rows: list[dict], folder: Path) -> Path:
    rows = sorted(rows, key=lambda r: r["landing"])
    columns: list[str] = []
    for r in rows:
        columns += [c for c in r if c not in columns and c != "traceback"]
    path = folder / RESULTS_CSV
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, columns, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    return path


def summarize(rows: list[dict]) -> dict:
    rows = sorted(rows, key=lambda r: r["landing"])
    by_pad: dict[str, dict] = {}
    for pad in sorted({r["pad"] for r in rows}):
        rs = [r for r in rows if r["pad"] == pad]
        errors = np.array([r["error_m"] for r in rs if r["outcome"] == "landed" and r["error_m"] is not None], float)
        by_pad[pad] = {
            "landings": len(rs),
            "landed": sum(r["outcome"] == "landed" for r in rs),
            "success": sum(bool(r["success"]) for r in rs),
            "unsafe": sum(bool(r["unsafe"]) for r in rs),
            "median_error_m": _q(errors, 50), "p95_error_m": _q(errors, 95),
            "max_error_m": None if errors.size == 0 else round(float(errors.max()), 4),
        }
    outcomes: dict[str, int] = {}
    for r in rows:
        outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
    faults: dict[str, dict[str, int]] = {}
    for r in rows:
        for kind in (r["faults"].split("+") if r["faults"] != "none" else ["none"]):
            d = faults.setdefault(kind, {"drawn": 0})
            d["drawn"] += 1
            d[r["outcome"]] = d.get(r["outcome"], 0) + 1
            if r["unsafe"]:
                d["unsafe"] = d.get("unsafe", 0) + 1
    unsafe = {k: sum(bool(r.get(f"unsafe_{k}")) for r in rows) for k in UNSAFE}
    # Each failure with its conditions, its faults and the unsafe flags it raised (a 0.0 condition is kept).
    failures = [{k: v for k, v in r.items() if k in ("landing", "mission", "faults", "outcome", "reason", "error_m")
                 or (k.startswith(("c.", "f.", "unsafe_")) and v is not False and v is not None)}
                for r in rows if not r["success"] and not (r["outcome"] in DECLARED_ENDS and not r["unsafe"])]
    med = np.array([r["frame_to_setpoint_median_ms"] for r in rows if r.get("frame_to_setpoint_median_ms") is not None], float)
    p99 = np.array([r["frame_to_setpoint_p99_ms"] for r in rows if r.get("frame_to_setpoint_p99_ms") is not None], float)
    latency = {"landings": int(med.size), "median_of_medians_ms": _q(med, 50), "median_of_p99s_ms": _q(p99, 50),
               "worst_p99_ms": None if p99.size == 0 else round(float(p99.max()), 1)}
    return {"landings": len(rows), "by_pad": by_pad, "outcomes": outcomes, "faults": faults, "unsafe": unsafe,
            "unsafe_total": sum(bool(r["unsafe"]) for r in rows), "frame_to_setpoint": latency, "failures": failures}


def _q(a: np.ndarray, q: float) -> float | None:
    return None if a.size == 0 else round(float(np.percentile(a, q)), 4)


def format_summary(spec: CampaignSpec, s: dict) -> str:
    cm = lambda v: "-" if v is None else f"{v * 100:.1f}"  # noqa: E731
    lines = [f"campaign {spec.name}: {s['landings']} landings, seed {spec.seed}", "",
             f"{'pad':<10}{'landings':>9}{'landed':>8}{'success':>9}{'unsafe':>8}{'median cm':>11}{'p95 cm':>8}{'max cm':>8}"]
    for pad, p in s["by_pad"].items():
        lines.append(f"{pad:<10}{p['landings']:>9}{p['landed']:>8}{p['success']:>9}{p['unsafe']:>8}"
                     f"{cm(p['median_error_m']):>11}{cm(p['p95_error_m']):>8}{cm(p['max_error_m']):>8}")
    lines += ["", "outcomes: " + ", ".join(f"{k} {v}" for k, v in sorted(s["outcomes"].items()))]
    lat = s["frame_to_setpoint"]
    if lat["landings"]:
        lines.append(f"frame -> setpoint latency over {lat['landings']} landings: median {lat['median_of_medians_ms']} ms; "
                     f"p99 {lat['median_of_p99s_ms']} ms (median landing), {lat['worst_p99_ms']} ms (worst)")
    lines.append("faults (drawn: how the landings ended):")
    for kind, d in sorted(s["faults"].items()):
        ends = ", ".join(f"{k} {v}" for k, v in sorted(d.items()) if k != "drawn")
        lines.append(f"  {kind:<16} {d['drawn']:>4}: {ends}")
    lines.append(f"unsafe outcomes: {s['unsafe_total']}" + "".join(
        f"\n  {UNSAFE[k]}: {v}" for k, v in s["unsafe"].items() if v))
    if s["failures"]:
        lines.append(f"failures ({len(s['failures'])}):")
        for f in s["failures"][:50]:
            lines.append("  " + json.dumps(f, default=str))
    return "\n".join(lines)


def write_plots(rows: list[dict], folder: Path) -> Path | None:
    """The error's CDF per pad type, and the error against each drawn condition (needs matplotlib)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    landed = [r for r in rows if r["outcome"] == "landed" and r["error_m"] is not None]
    conds = sorted({k for r in rows for k, v in r.items() if k.startswith("c.") and isinstance(v, (int, float))})
    n = 1 + len(conds)
    cols = min(n, 4)
    fig, axes = plt.subplots((n + cols - 1) // cols, cols, figsize=(4 * cols, 3.2 * ((n + cols - 1) // cols)), squeeze=False)
    ax = axes.flat[0]
    for pad in sorted({r["pad"] for r in landed}):
        e = np.sort([r["error_m"] * 100 for r in landed if r["pad"] == pad])
        ax.step(e, np.arange(1, e.size + 1) / e.size, where="post", label=f"{pad} ({e.size})")
    ax.set_xlabel("landing error (cm)")
    ax.set_ylabel("fraction of landings")
    ax.legend()
    ax.grid(alpha=0.3)
    for ax, c in zip(list(axes.flat)[1:], conds):
        for pad in sorted({r["pad"] for r in landed}):
            pts = [(r[c], r["error_m"] * 100) for r in landed if r["pad"] == pad and isinstance(r.get(c), (int, float))]
            if pts:
                ax.scatter(*zip(*pts), s=8, label=pad)
        ax.set_xlabel(c[2:])
        ax.set_ylabel("error (cm)")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.tight_layout()
    path = folder / PLOTS_PNG
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def write_results(loaded: LoadedCampaign, rows: list[dict], folder: Path) -> dict:
    write_rows(rows, folder)
    s = summarize(rows)
    (folder / SUMMARY_JSON).write_text(json.dumps({"spec": loaded.spec.model_dump(mode="json"), **s}, indent=2, default=str))
    (folder / SUMMARY_TXT).write_text(format_summary(loaded.spec, s) + "\n")
    write_plots(rows, folder)
    return s
