"""What the fake autopilot saw, for tests and the `sim` summary to judge the companion by."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from companion.geometry import polygons_overlap
from companion.safety.overlap import pad_polygon_ne

PHASE_TEXT = re.compile(r"^PL ([a-z_]+): ")
# Mode changes the companion did not ask for (the fake autopilot's causes).
FOREIGN_MODE_CAUSES = ("pilot", "failsafe")
LINK_DROP_EVENT = re.compile(r"^link drop for ([0-9.]+) s")
MODE_COMMANDS = {176, 21, 20, 22}  # DO_SET_MODE, NAV_LAND, NAV_RETURN_TO_LAUNCH, NAV_TAKEOFF


@dataclass
class FlightRecord:
    raw: dict

    @property
    def touchdown(self) -> dict | None:
        return self.raw["touchdown"]

    @property
    def landing_error_m(self) -> float | None:
        td = self.touchdown
        return None if td is None else td["error_m"]

    def mode_changes(self) -> list[tuple[float, str, str]]:
        return [tuple(m) for m in self.raw["modes"]]

    def setpoints(self) -> list[tuple]:
        return self.raw["setpoints"]

    def commands(self) -> list[tuple]:
        return self.raw["commands"]

    def statustexts(self) -> list[str]:
        return [t[2] for t in self.raw["statustext"]]

    def phase_entries(self) -> list[tuple[float, str]]:
        """(time, phase) of each transition, from the companion's "PL <phase>: ..." STATUSTEXTs as the
        autopilot received them: there also when a run ends at its time limit, without a result."""
        entries = []
        for t, _severity, text in self.raw["statustext"]:
            m = PHASE_TEXT.match(text)
            if m:
                entries.append((float(t), m.group(1)))
        return entries

    def events(self) -> list[str]:
        return [e[1] for e in self.raw["events"]]

    def offboard_intervals(self) -> list[tuple[float, float]]:
        """(start, end) of each stretch the vehicle spent armed in OFFBOARD."""
        out = []
        disarmed = self.raw.get("disarmed_t")
        for a, b in self._mode_intervals("OFFBOARD"):
            if disarmed is not None:
                if disarmed <= a:
                    continue
                b = min(b, disarmed)
            out.append((a, b))
        return out

    def _mode_intervals(self, wanted: str) -> list[tuple[float, float]]:
        out, start = [], None
        for t, mode, _cause in self.mode_changes():
            if mode == wanted and start is None:
                start = t
            elif mode != wanted and start is not None:
                out.append((start, t))
                start = None
        if start is not None:
            last = self.raw["trajectory"][-1][0] if self.raw["trajectory"] else start
            out.append((start, last))
        return out

    def host_stalls(self) -> list[tuple[float, float]]:
        """(start, end) of the times the host froze the autopilot's core (its loop could not
        run) or the companion's core (the freeze watch pinned there woke late)."""
        own = [(t - d, t) for t, d in self.raw.get("loop_stalls", [])]
        return sorted(own + [tuple(f) for f in self.raw.get("companion_core_freezes", [])])

    def running_time_between(self, a: float, b: float) -> float:
        """b - a less the time during which the host froze a core of the simulation in between
        (overlapping freezes of both cores count once)."""
        frozen, end = 0.0, a
        for s0, s1 in self.host_stalls():
            s0, s1 = max(s0, end, a), min(s1, b)
            if s1 > s0:
                frozen += s1 - s0
                end = s1
        return b - a - frozen

    def max_setpoint_gap_in_offboard(self, until: float | None = None, excuse_host_stalls: bool = False,
                                     excuse_link_outages: bool = False) -> float:
        return self.worst_setpoint_gap(until, excuse_host_stalls, excuse_link_outages)[2]

    def link_outages(self) -> list[tuple[float, float]]:
        """(start, end) of each scripted link outage (nothing got through either way)."""
        out = []
        for t, text in self.raw["events"]:
            m = LINK_DROP_EVENT.match(text)
            if m:
                out.append((float(t), float(t) + float(m.group(1))))
        return out

    def worst_setpoint_gap(self, until: float | None = None, excuse_host_stalls: bool = False,
                           excuse_link_outages: bool = False) -> tuple[float, float, float]:
        """Longest gap between consecutive setpoints received while in OFFBOARD (seconds).

        With excuse_host_stalls, time during which the simulator itself was frozen (the whole
        virtual machine paused, as happens on shared CI hosts) is taken out of each gap: nothing
        on the machine could send then. A companion that merely falls behind is not excused,
        since the simulator's own loop keeps running in its own process. With
        excuse_link_outages, the time of a scripted link outage is taken out too (the setpoints
        were sent, and lost).
        """
        outages = self.link_outages() if excuse_link_outages else []
        times = np.array([s[0] for s in self.setpoints()])
        worst = (0.0, 0.0, 0.0)
        for start, end in self.offboard_intervals():
            end = min(end, until) if until is not None else end
            inside = times[(times >= start) & (times <= end)]
            edges = np.concatenate([[start], inside, [end]])
            for a, b in zip(edges[:-1], edges[1:]):
                gap = self.running_time_between(a, b) if excuse_host_stalls else b - a
                gap -= sum(max(0.0, min(b, o1) - max(a, o0)) for o0, o1 in outages)
                if gap > worst[2]:
                    worst = (float(a), float(b), float(gap))
        return worst

    def trajectory(self) -> np.ndarray:
        """Columns: t, n, e, d, vn, ve, vd, yaw (true state)."""
        return np.array([row[:8] for row in self.raw["trajectory"]], dtype=float)

    def horizontal_speed_rms(self, t0: float, t1: float) -> float:
        """RMS true horizontal speed between two times: how much the vehicle moves (oscillates)."""
        tr = self.trajectory()
        m = (tr[:, 0] >= t0) & (tr[:, 0] <= t1)
        if not m.any():
            return math.nan
        return float(np.sqrt(np.mean(tr[m, 4] ** 2 + tr[m, 5] ** 2)))

    def obstacle_footprints(self, row: list) -> list[np.ndarray | None]:
        """True ground footprints (4, 2) of the obstacles in one logged row (None: not there)."""
        from .obstacles import footprint_corners

        return [footprint_corners(st[1:3], st[3], size) if st[0] > 0.5 else None
                for st, size in zip(row, self.raw.get("obstacle_sizes", []))]

    def obstacle_entries(self, pad_size_m: float, margin_m: float) -> list[float | None]:
        """For each obstacle, when its true footprint first came within the margin of the pad."""
        area = self._pad_area(pad_size_m, margin_m)
        first: list[float | None] = [None] * len(self.raw.get("obstacle_sizes", []))
        for t, row in self.raw.get("obstacles", []):
            for i, fp in enumerate(self.obstacle_footprints(row)):
                if first[i] is None and fp is not None and polygons_overlap(fp, area):
                    first[i] = t
        return first

    def obstacles_inside_margin_at_touchdown(self, pad_size_m: float, margin_m: float) -> list[int]:
        td = self.touchdown
        if td is None:
            return []
        area = self._pad_area(pad_size_m, margin_m)
        return [i for i, fp in enumerate(self.obstacle_footprints(td.get("obstacles", [])))
                if fp is not None and polygons_overlap(fp, area)]

    def _pad_area(self, pad_size_m: float, margin_m: float) -> np.ndarray:
        return pad_polygon_ne(self.raw["pad_ned"], self.raw["pad_heading_rad"], pad_size_m, margin_m)

    def descent_stopped_after(self, t: float, max_down_m_s: float = 0.1) -> float | None:
        """The first time at or after t at which the true descent rate is below max_down_m_s."""
        tr = self.trajectory()
        later = tr[(tr[:, 0] >= t) & (tr[:, 6] < max_down_m_s)]
        return float(later[0, 0]) if len(later) else None

    def latest_moving_setpoint_after_foreign_mode_change(self) -> float | None:
        """How long after a mode change by the pilot or the autopilot's failsafe the companion still
        sent a setpoint with motion (running time, host freezes subtracted), until it next changed
        the mode itself; None where no foreign change came. MAVSDK re-sends the last setpoint by
        itself for a moment, so a small figure is expected; the limit is the campaign's."""
        changes = self.mode_changes()
        worst = None
        for k, (t_f, _mode, cause) in enumerate(changes):
            if cause not in FOREIGN_MODE_CAUSES:
                continue
            until = next((t for t, _m, c in changes[k + 1:] if c == "command"), math.inf)
            moving = [s[0] for s in self.setpoints() if t_f < s[0] < until and abs(s[3]) + abs(s[4]) + abs(s[5]) > 1e-6]
            late = self.running_time_between(t_f, moving[-1]) if moving else 0.0
            worst = late if worst is None else max(worst, late)
        return worst

    def mode_commands_after_pilot(self) -> list[tuple]:
        """Mode commands from the companion after the pilot's first mode change (the pilot wins)."""
        t_pilot = self.time_of_mode_change_by("pilot")
        return [] if t_pilot is None else [c for c in self.commands() if c[0] > t_pilot and c[1] in MODE_COMMANDS]

    def time_of_mode_change_by(self, cause: str) -> float | None:
        return next((t for t, _m, c in self.mode_changes() if c == cause), None)

    def time_of_mode(self, mode: str, cause: str | None = None) -> float | None:
        for t, m, c in self.mode_changes():
            if m == mode and (cause is None or c == cause):
                return t
        return None

    def summary(self) -> dict:
        td = self.touchdown
        return {
            "scenario": self.raw["scenario"],
            "touchdown": td,
            "landing_error_m": None if td is None else round(td["error_m"], 4),
            "final_mode": self.mode_changes()[-1][1] if self.mode_changes() else None,
            "max_setpoint_gap_s": round(self.max_setpoint_gap_in_offboard(), 4),
            "max_setpoint_gap_excluding_host_stalls_s": round(self.max_setpoint_gap_in_offboard(excuse_host_stalls=True), 4),
            "host_stalls": len(self.host_stalls()),
            "events": self.events(),
            "statustexts": self.statustexts(),
            "yaw_error_deg": None if td is None else round(td["yaw_error_deg"], 2),
        }


def horizontal_speed(traj: np.ndarray) -> np.ndarray:
    return np.hypot(traj[:, 4], traj[:, 5])


def finite(x: float) -> bool:
    return x is not None and math.isfinite(x)
