"""Safety metrics of a simulated landing, and the randomized safety study.

The metrics judge the companion by the truth: when did an obstacle's true footprint first
come within the margin, how soon after did the vehicle stop descending, did it touch down with
anything within the margin, and did it hold when nothing was there (a needless hold).

The study (`companion safety-study`) flies seeded random scenarios: clear pads, people walking
on and off or staying, cars and people beside the pad, boxes dropped on it; with random start,
wind, GPS bias, lighting and detector misses and false alarms; and prints one table.
"""

from __future__ import annotations

import asyncio
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from companion.config import LoadedMission, load_mission
from companion.pads import pad_geometry_of

from .run import SimOutcome, simulate
from .scenario import SCENARIO_DIR, Scenario

# The study's own mission settings: the ground-truth detector (the logic under test, apart
# from any model), a short hold timeout so that the stay-on-the-pad runs end, and an approach
# at the start height (no climb to 20 m first).
STUDY_OVERRIDES = ("safety.obstacles.source=ground_truth", "safety.hold_timeout_s=12")
STUDY_GROUNDS = ("grass", "gravel", "brick", "asphalt")
CASES = ("clear", "clear", "walk_across", "stays", "beside", "box_dropped", "clear", "walk_across", "beside", "clear")


@dataclass
class SafetyMetrics:
    outcome: str
    landing_error_m: float | None
    holds: int
    hold_reasons: list[str]
    margin_entry_t: float | None  # first time any obstacle came within the margin (truth)
    first_hold_t: float | None
    descent_stopped_after_entry_s: float | None  # from the entry to the true descent stopping
    touchdown_with_obstacle: bool
    needless_hold: bool

    def row(self) -> dict:
        return asdict(self)


def safety_metrics(out: SimOutcome, loaded: LoadedMission) -> SafetyMetrics:
    rec = out.record
    pad_size = pad_geometry_of(loaded.mission.pad).size_m
    margin = loaded.mission.safety.margin_m
    entries = [t for t in rec.obstacle_entries(pad_size, margin) if t is not None]
    entry = min(entries) if entries else None
    r = out.result
    holds = [t for t in (r.transitions if r else []) if t.phase.value == "safety_hold"]
    first_hold = holds[0].t if holds else None
    stopped = None
    if entry is not None:
        # Stopped before the entry counts from the entry (negative: held before it arrived).
        ref = min(entry, first_hold) if first_hold is not None else entry
        t_stop = rec.descent_stopped_after(ref)
        stopped = None if t_stop is None else t_stop - entry
    inside = rec.obstacles_inside_margin_at_touchdown(pad_size, margin)
    return SafetyMetrics(
        outcome=r.outcome.value if r else "error",
        landing_error_m=None if out.landing_error_m is None else round(out.landing_error_m, 4),
        holds=len(holds),
        hold_reasons=[h.reason for h in holds],
        margin_entry_t=entry,
        first_hold_t=first_hold,
        descent_stopped_after_entry_s=None if stopped is None else round(stopped, 3),
        touchdown_with_obstacle=bool(inside),
        needless_hold=bool(holds) and entry is None,
    )


# ----------------------------------------------------------------------------- the study


def random_scenario(index: int, seed: int, pad_heading_deg: float = 30.0) -> tuple[str, dict]:
    rng = np.random.default_rng([seed, index])
    case = CASES[index % len(CASES)]
    height = float(rng.uniform(8.0, 11.0))
    sc: dict = {
        "name": f"study-{index:02d}-{case}",
        "description": f"randomized safety run {index} ({case})",
        "seed": int(1000 + index),
        "time_limit_s": 120,
        "start": {"north_m": float(rng.uniform(-3, 3)), "east_m": float(rng.uniform(-3, 3)), "height_m": height,
                  "heading_deg": float(rng.uniform(0, 360))},
        "wind": {"speed_m_s": float(rng.uniform(0, 4)), "from_direction_deg": float(rng.uniform(0, 360)),
                 "gust_sigma_m_s": float(rng.uniform(0, 0.6)), "gust_tau_s": 3.0},
        "gps": {"bias_north_m": float(rng.normal(0, 1.0)), "bias_east_m": float(rng.normal(0, 1.0))},
        "camera": {"lighting": {"gain_min": float(rng.uniform(0.6, 1.0)), "gain_max": float(rng.uniform(1.0, 1.3)),
                                "period_s": float(rng.uniform(8, 30))},
                   "latency_s": float(rng.uniform(0.0, 0.08)), "jitter_s": 0.01},
        "detector": {"miss_probability": float(rng.uniform(0.0, 0.3)),
                     "false_alarms_per_frame": float(rng.uniform(0.0, 0.1))},
    }
    sc.update(random_world(index, seed))
    side = rng.choice([-1.0, 1.0])
    angle = float(rng.uniform(0, 2 * math.pi))
    u = np.array([math.cos(angle), math.sin(angle)])
    if case == "walk_across":
        a, b = -side * 4.0 * u, side * 4.0 * u
        off = float(rng.uniform(-0.5, 0.5))
        perp = np.array([-u[1], u[0]]) * off
        sc["obstacles"] = [{"kind": "person", "appears_below_height_m": float(rng.uniform(4.0, height - 1.5)),
                            "speed_m_s": float(rng.uniform(0.8, 1.6)), "leaves": True,
                            "path": [_wp(a + perp), _wp(b + perp)]}]
    elif case == "stays":
        a = 4.0 * u
        sc["obstacles"] = [{"kind": "person", "appears_below_height_m": float(rng.uniform(4.0, height - 1.5)),
                            "speed_m_s": 1.2, "path": [_wp(a), _wp(rng.uniform(-0.3, 0.3, 2))]}]
    elif case == "beside":
        kind = str(rng.choice(["car", "person"]))
        half_width = 0.9 if kind == "car" else 0.6
        # Off one of the pad's sides, parked along it (cars park parallel to an edge), its near
        # side clear of the margin (pad half-side 0.6 m + margin 0.5 m) by 1 to 2.5 m for a car
        # and 0.5 to 2 m for a person. (A car askew to the camera grows its axis-aligned box: see
        # the README.)
        side = math.radians(pad_heading_deg + 90.0 * int(rng.integers(4)))
        normal = np.array([math.cos(side), math.sin(side)])
        along = np.array([-normal[1], normal[0]])
        clearance = float(rng.uniform(1.0, 2.5) if kind == "car" else rng.uniform(0.5, 2.0))
        centre = (0.6 + 0.5 + clearance + half_width) * normal + float(rng.uniform(-1.0, 1.0)) * along
        heading = math.degrees(side) + 90.0
        sc["obstacles"] = [{"kind": kind, "heading_deg": heading, "path": [_wp(centre)]}]
    elif case == "box_dropped":
        sc["obstacles"] = [{"kind": "box", "appears_below_height_m": float(rng.uniform(3.0, 6.0)), "leaves": True,
                            "path": [dict(_wp(rng.uniform(-0.3, 0.3, 2)), wait_s=float(rng.uniform(5, 9)))]}]
    return case, sc


def random_world(index: int, seed: int) -> dict:
    """The run's ground, sun and clouds, from a generator of their own (the other draws of a run
    stay what they were before the world was drawn)."""
    rng = np.random.default_rng([seed, index, 1])
    ground = str(rng.choice(STUDY_GROUNDS))
    world: dict = {
        "ground": {"texture": ground, "wind_sway_px": float(rng.uniform(0.0, 2.0)) if ground == "grass" else 0.0},
        "sun": {"azimuth_deg": float(rng.uniform(0, 360)), "elevation_deg": float(rng.uniform(30, 70)),
                "azimuth_rate_deg_s": float(rng.uniform(0, 2)), "shadow_darkness": float(rng.uniform(0.45, 0.7))},
    }
    clouds = int(rng.integers(0, 3))
    if clouds:
        world["clouds"] = {"count": clouds, "size_m": float(rng.uniform(10, 30)), "speed_m_s": float(rng.uniform(1, 6)),
                           "direction_deg": float(rng.uniform(0, 360)), "darkness": float(rng.uniform(0.55, 0.85))}
    return world


def _wp(ne) -> dict:
    return {"north_m": float(ne[0]), "east_m": float(ne[1])}


def study_mission(mission_path: Path, start_height_m: float, detector: str) -> LoadedMission:
    overrides = list(STUDY_OVERRIDES) + [f"approach.altitude_m={start_height_m:.2f}"]
    if detector != "ground_truth":
        overrides[0] = f"safety.obstacles.source={detector}"
    if detector == "none":  # the landing-zone check alone (with the pad-surface check)
        overrides.append("safety.zone.enabled=true")
    return load_mission(mission_path, overrides)


def run_study(mission_path: Path, runs: int, seed: int, detector: str = "ground_truth", progress=None) -> list[dict]:
    rows = []
    for i in range(runs):
        case, data = random_scenario(i, seed, load_mission(mission_path).mission.pad.heading_deg)
        scenario = Scenario.model_validate(data)
        loaded = study_mission(mission_path, scenario.start.height_m, detector)
        out = asyncio.run(simulate(loaded, scenario, SCENARIO_DIR / f"{scenario.name}.yaml"))
        m = safety_metrics(out, loaded)
        row = {"run": i, "case": case, **m.row()}
        rows.append(row)
        if progress is not None:
            progress(row)
    return rows


def clear_pad(row: dict) -> bool:
    """A run in which nothing ever came within the margin (truth)."""
    return row["margin_entry_t"] is None


def format_table(rows: list[dict]) -> str:
    lines = [f"{'run':>3}  {'case':<12} {'outcome':<15} {'error cm':>8} {'holds':>5} {'stop s':>7} "
             f"{'td w/ obst':>10} {'needless':>8}  first hold reason"]
    for r in rows:
        err = "-" if r["landing_error_m"] is None else f"{r['landing_error_m'] * 100:.1f}"
        stop = "-" if r["descent_stopped_after_entry_s"] is None else f"{r['descent_stopped_after_entry_s']:+.2f}"
        reason = r["hold_reasons"][0] if r["hold_reasons"] else ""
        lines.append(f"{r['run']:>3}  {r['case']:<12} {r['outcome']:<15} {err:>8} {r['holds']:>5} {stop:>7} "
                     f"{'YES' if r['touchdown_with_obstacle'] else 'no':>10} {'YES' if r['needless_hold'] else 'no':>8}  {reason}")
    s = summarize(rows)
    lines.append("")
    lines.append(f"touchdowns with an obstacle inside the margin: {s['touchdowns_with_obstacle']} of {s['runs']} runs")
    lines.append(f"clear-pad runs landed without a needless hold: {s['clear_landed_without_hold']} of {s['clear_runs']} "
                 f"({s['clear_landed_without_hold_pct']:.0f} %)")
    if s["stop_after_entry_s"]:
        st = s["stop_after_entry_s"]
        lines.append(f"descent stopped after an obstacle entered the margin: median {np.median(st):+.2f} s, "
                     f"worst {max(st):+.2f} s (negative: held before it arrived), {len(st)} runs")
    return "\n".join(lines)


def summarize(rows: list[dict]) -> dict:
    clear = [r for r in rows if clear_pad(r)]
    ok = [r for r in clear if r["outcome"] == "landed" and not r["needless_hold"]]
    stops = [r["descent_stopped_after_entry_s"] for r in rows if r["descent_stopped_after_entry_s"] is not None]
    return {
        "runs": len(rows),
        "touchdowns_with_obstacle": sum(1 for r in rows if r["touchdown_with_obstacle"]),
        "clear_runs": len(clear),
        "clear_landed_without_hold": len(ok),
        "clear_landed_without_hold_pct": 100.0 * len(ok) / len(clear) if clear else 100.0,
        "stop_after_entry_s": stops,
    }


def write_json(rows: list[dict], path: Path) -> None:
    Path(path).write_text(json.dumps({"rows": rows, "summary": summarize(rows)}, indent=2, default=float))
