"""Flight records: every landing writes one folder.

    log.jsonl    one JSON object a line: "frame" (capture and processing times, features seen,
                 pad estimate, its sigma and position covariance, height source), "obstacles" (detections and
                 confirmed tracks), "control" (phase, vehicle position, setpoint), "event"
                 (transitions, holds, warnings, pad surface cells covered)
    summary.json the outcome, time per phase, holds, retries; the landing error where known
    report.png   trajectory over the pad, horizontal error and height against time with the
                 phases shaded, and the setpoints; `companion report DIR` rebuilds it from the log
"""

from __future__ import annotations

import json
import logging
import threading
import time
from pathlib import Path

import numpy as np

from .errors import ConfigError
from .files import MAX_RECORD_BYTES, read_text

CONTROL_EVERY_N_TICKS = 5  # 10 Hz of control lines is plenty to plot


def new_run_folder(base: Path, name: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    folder = base / f"{stamp}-{name}"
    n = 1
    while folder.exists():
        n += 1
        folder = base / f"{stamp}-{name}-{n}"
    folder.mkdir(parents=True)
    return folder


class FlightRecorder:
    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._f = open(self.folder / "log.jsonl", "w", encoding="utf-8")
        self._lock = threading.Lock()  # frames come from the detection thread
        self._ticks = 0

    def _write(self, obj: dict) -> None:
        line = json.dumps(obj, separators=(",", ":"))
        with self._lock:
            self._f.write(line + "\n")

    def frame(self, capture_t: float, features, estimate, height_source: str | None) -> None:
        obj = {"kind": "frame", "t": time.monotonic(), "capture_t": capture_t, "features": list(features or [])}
        if estimate is not None:
            obj["pad_ned"] = [round(float(v), 4) for v in estimate.position_ned]
            obj["pad_sigma_m"] = round(estimate.horizontal_sigma_m, 4)
            c = estimate.covariance
            # Position covariance, upper triangle: nn, ne, nd, ee, ed, dd (m^2).
            obj["pad_cov"] = [float(f"{c[i, j]:.3g}") for i in range(3) for j in range(i, 3)]
        if height_source:
            obj["height_source"] = height_source
        self._write(obj)

    def control(self, phase: str, position_ned, setpoint, estimate) -> None:
        self._ticks += 1
        if self._ticks % CONTROL_EVERY_N_TICKS:
            return
        obj = {"kind": "control", "t": time.monotonic(), "phase": phase,
               "pos": [round(float(v), 3) for v in position_ned],
               "sp": [round(setpoint.north_m_s, 3), round(setpoint.east_m_s, 3), round(setpoint.down_m_s, 3)]}
        if estimate is not None:
            obj["pad"] = [round(float(v), 3) for v in estimate.position_ned]
            # The pad's apparent motion in the landing's frame (the autopilot's velocity error, or
            # a moving pad's own), as the controller fed it forward.
            obj["pad_v"] = [round(float(v), 3) for v in (*estimate.velocity_ne, estimate.velocity_down_m_s)]
        self._write(obj)

    def obstacles(self, capture_t: float, detections: list, tracks: list, printed: list = ()) -> None:
        """One obstacle-detector frame: (label, score, box px) detections, confirmed
        (id, label, north/east, velocity) tracks, and the detections that were the pad's print."""
        self._write({"kind": "obstacles", "t": time.monotonic(), "capture_t": capture_t,
                     "detections": detections, "tracks": tracks, "printed": list(printed)})

    def zone(self, capture_t: float, judged: str, corners: int, baseline_m: float, findings: list, tracks: list) -> None:
        """One landing-zone check: what it could judge ("heights", "motion", or why nothing), the
        corners tracked, the camera's travel between the frames, (kind, height m, corners,
        north/east) findings and confirmed (id, name, north/east, velocity) tracks."""
        self._write({"kind": "zone", "t": time.monotonic(), "capture_t": capture_t, "judged": judged, "corners": corners,
                     "baseline_m": baseline_m, "findings": findings, "tracks": tracks})

    def event(self, kind: str, text: str, **extra) -> None:
        self._write({"kind": "event", "t": time.monotonic(), "event": kind, "text": text, **extra})

    def close(self, summary: dict, truth: dict | None = None) -> None:
        with self._lock:
            self._f.close()
        (self.folder / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
        if truth is not None:
            (self.folder / "truth.json").write_text(json.dumps(truth, default=float))
        if can_plot():
            write_report(self.folder)
        else:  # the drone's base install has no matplotlib: `companion report FOLDER` draws it elsewhere
            logging.getLogger(__name__).info("no matplotlib here: report.png not drawn (companion report %s)", self.folder)


def can_plot() -> bool:
    """Whether matplotlib is installed (the `sim` and `eval` extras; not the drone's base install)."""
    import importlib.util

    return importlib.util.find_spec("matplotlib") is not None


# What each kind of log line must hold for the report: key -> how many numbers (0: any JSON value).
LOG_LINE_FIELDS = {"control": {"pos": 3, "sp": 3}, "event": {"event": 0}}


def read_log(folder: Path) -> list[dict]:
    """A flight record's log lines, each checked for what the report reads from it."""
    path = Path(folder) / "log.jsonl"

    def refuse(problem, field=None, value=None):
        return ConfigError(path, field, value, problem, has_value=field is not None and value is not None)

    text = read_text(path, MAX_RECORD_BYTES, lambda problem: refuse(
        "no flight log here" if problem == "file not found" else problem))
    out = []
    for i, line in enumerate(text.splitlines(), 1):
        try:
            obj = json.loads(line, parse_constant=lambda name: float("nan"))
        except json.JSONDecodeError as exc:
            raise refuse(f"not JSON ({exc.msg})", f"line {i}") from None
        if not isinstance(obj, dict) or not isinstance(obj.get("kind"), str):
            raise refuse("not a log object with a 'kind'", f"line {i}")
        if not isinstance(obj.get("t"), (int, float)) or isinstance(obj["t"], bool) or not np.isfinite(obj["t"]):
            raise refuse("a time 't' (a number) is needed", f"line {i}.t", obj.get("t"))
        for key, n in LOG_LINE_FIELDS.get(obj["kind"], {}).items():
            value = obj.get(key)
            if value is None or (n and not (isinstance(value, list) and len(value) >= n
                                            and all(isinstance(v, (int, float)) for v in value[:n]))):
                raise refuse(f"a {obj['kind']} line needs '{key}'" + (f" ({n} numbers)" if n else ""),
                             f"line {i}.{key}", value)
        out.append(obj)
    return out


def write_report(folder: Path) -> Path:
    """Draw report.png from the folder's log (and the simulator's truth, if present)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    log = read_log(folder)
    control = [r for r in log if r["kind"] == "control"]
    events = [r for r in log if r["kind"] == "event" and r["event"] == "transition"]
    t0 = min((r["t"] for r in log), default=0.0)
    fig, (ax_xy, ax_err, ax_h) = plt.subplots(1, 3, figsize=(16, 5))
    if control:
        t = np.array([r["t"] - t0 for r in control])
        pos = np.array([r["pos"] for r in control])
        pad = np.array([r.get("pad", [np.nan] * 3) for r in control])
        sp = np.array([r["sp"] for r in control])
        rel = pos - pad
        ax_xy.plot(rel[:, 1], rel[:, 0], "-", lw=1, label="vehicle relative to pad estimate")
        ax_xy.plot(0, 0, "ks", ms=10, label="pad")
        ax_xy.set_xlabel("east of pad (m)")
        ax_xy.set_ylabel("north of pad (m)")
        ax_xy.axis("equal")
        err = np.hypot(rel[:, 0], rel[:, 1])
        ax_err.semilogy(t, np.maximum(err, 1e-3), label="horizontal error to estimate (m)")
        ax_err.plot(t, np.hypot(sp[:, 0], sp[:, 1]), lw=0.8, label="horizontal setpoint (m/s)")
        ax_h.plot(t, pad[:, 2] - pos[:, 2], label="height above pad (m)")
        ax_h.plot(t, sp[:, 2], lw=0.8, label="down setpoint (m/s)")
    truth_path = folder / "truth.json"
    if truth_path.is_file():
        # The simulator's own file (it may hold NaN): through the gate, parsed as written.
        truth = json.loads(read_text(truth_path, MAX_RECORD_BYTES, lambda problem: ConfigError(truth_path, None, problem=problem)))
        tr = np.array(truth["trajectory"], float)
        padt = np.array(truth["pad_ned"], float)
        if tr.size:
            ax_xy.plot(tr[:, 2] - padt[1], tr[:, 1] - padt[0], "--", lw=0.8, label="true path (simulator)")
        td = truth.get("touchdown")
        if td:
            ax_xy.plot(td["error_east_m"], td["error_north_m"], "rx", ms=10, label=f"touchdown {td['error_m'] * 100:.1f} cm")
    ends = [e["t"] - t0 for e in events[1:]] + [max((r["t"] for r in log), default=t0) - t0]
    for i, (e, end) in enumerate(zip(events, ends)):
        for ax in (ax_err, ax_h):
            ax.axvspan(e["t"] - t0, end, alpha=0.08 if i % 2 else 0.16, color="C2")
        ax_h.text(e["t"] - t0, ax_h.get_ylim()[1], e.get("phase", ""), rotation=90, va="top", fontsize=7)
    for ax in (ax_err, ax_h):
        ax.set_xlabel("time (s)")
    for ax in (ax_xy, ax_err, ax_h):
        if ax.get_legend_handles_labels()[0]:  # an empty log (no link) has nothing to label
            ax.legend(fontsize=8)
    fig.suptitle(f"flight record {folder.name}")
    fig.tight_layout()
    out = folder / "report.png"
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
