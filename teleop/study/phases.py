"""A trial's M and T split by phase, from its session-log records alone.

Every tick of a trial gets one phase, from what the log shows (the mode, the jaws' command and
the ring's pose), never from the operator's intent:

- "auto": the policy drives (mode AUTO);
- "to grasp": after AUTO (the handover, the person finding the wall) or from the start of a
  manual trial, until the jaws begin the closing that grasps the ring;
- "grasp": from then until the ring leaves its peg (its centre `LIFT_MM` above where it
  started);
- "carry": the ring off its peg, until the place phase;
- "place": from the tick after which the ring's centre stays within `PLACE_RADIUS_MM` (in x
  and y) of where it ends, to the trial's end: aligning over the target peg, lowering, release.

A tick's share of M is the controller step it counted (`session_log.controller_steps_mm`, the
same deadband as M), and its share of T is the time to the next tick (the last one's, to the
trial's end) on the log's timebase, the first tick's from the trial's start: the phases sum to
the trial's M and, for a successful trial, its T, exactly.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from teleop.session_log import TRAVEL_DEADBAND_MM, controller_steps_mm, records_by_trial, trial_records
from teleop.study.protocol import LegResult, ProcedureMetrics, procedure_metrics

PHASES = ("auto", "to grasp", "grasp", "carry", "place")
LIFT_MM = 2.0
"""The ring has left its peg once its centre is this far above where the trial started it."""
PLACE_RADIUS_MM = 3.0
"""The place phase starts once the ring's centre stays this close (x, y) to where it ends."""


@dataclasses.dataclass(frozen=True)
class PhaseSplit:
    """One trial's M (mm) and time (s) per phase."""

    M_mm: dict[str, float]
    T_s: dict[str, float]


def tick_phases(ticks: Sequence[dict], ring_start_mm: Sequence[float]) -> list[str]:
    """The phase of each tick record of one trial (see the module)."""
    n = len(ticks)
    if n == 0:
        return []
    for tick in ticks:
        if tick.get("ring_mm") is None or (tick.get("tool") or {}).get("jaw_deg") is None:
            raise ValueError(
                f"trial {tick.get('trial')}, tick at t = {tick.get('t')}: no ring_mm or tool jaw_deg; "
                "the phases need both (a log from an older runtime?)"
            )
    ring = np.asarray([t["ring_mm"] for t in ticks], float)
    jaw = np.asarray([t["tool"]["jaw_deg"] for t in ticks], float)
    lifted = np.flatnonzero(ring[:, 2] > float(ring_start_mm[2]) + LIFT_MM)
    lift = int(lifted[0]) if lifted.size else n
    grasp = _closing_start(jaw, lift)
    place = n
    if lift < n:
        away = np.linalg.norm(ring[:, :2] - ring[-1, :2], axis=1) > PLACE_RADIUS_MM
        after = np.flatnonzero(away[lift:])
        place = lift + (int(after[-1]) + 1 if after.size else 0)
    phases = []
    for i, tick in enumerate(ticks):
        if tick.get("mode") == "AUTO":
            phases.append("auto")
        elif i < grasp:
            phases.append("to grasp")
        elif i < lift:
            phases.append("grasp")
        elif i < place:
            phases.append("carry")
        else:
            phases.append("place")
    return phases


def _closing_start(jaw: np.ndarray, end: int) -> int:
    """The first tick of the jaws' last closing before tick `end`: back over the ticks that hold
    the jaws' command where it is, then over those that close them; `end` if they did not close."""
    i = end
    while i > 1 and jaw[i - 1] == jaw[i - 2]:
        i -= 1
    held = i
    while i > 1 and jaw[i - 1] < jaw[i - 2]:
        i -= 1
    return end if i == held else i


def trial_phases(
    records: Sequence[dict], trial: int, min_step_mm: float = TRAVEL_DEADBAND_MM, rows: Sequence[dict] | None = None
) -> PhaseSplit:
    """M and T of one trial of a session log, per phase (`PHASES`); `rows`: its records, if already picked."""
    rows = trial_records(records, trial) if rows is None else rows
    start = next(r for r in rows if r.get("type") == "trial_start")
    ticks = [r for r in rows if r.get("type") == "tick"]
    end = next((r for r in rows if r.get("type") == "trial_end"), None)
    header = next((r for r in records if r.get("type") == "header"), {})
    clock = "wall_s" if header.get("timebase") == "wall" else "t"
    phases = tick_phases(ticks, start["ring_mm"])
    steps = controller_steps_mm(ticks, min_step_mm)
    times = [float(t[clock]) for t in ticks] + [float((end or (ticks[-1] if ticks else start))[clock])]
    travel = dict.fromkeys(PHASES, 0.0)
    duration = dict.fromkeys(PHASES, 0.0)
    previous = float(start[clock])
    for i, phase in enumerate(phases):
        travel[phase] += steps[i]
        duration[phase] += times[i + 1] - previous
        previous = times[i + 1]
    return PhaseSplit(travel, duration)


def procedure_phases(records: Sequence[dict], legs: Sequence[LegResult]) -> list[tuple[ProcedureMetrics, PhaseSplit]]:
    """Per procedure of a session log (`legs`: its legs, `report.legs_from_log`): its metrics and
    the phases summed over its legs."""
    by_trial = records_by_trial(records)
    splits = {leg.trial: trial_phases(records, leg.trial, rows=by_trial.get(leg.trial, [])) for leg in legs}
    out = []
    for metrics in procedure_metrics(legs):
        trials = [leg.trial for leg in legs if leg.leg.procedure == metrics.procedure]
        travel = {p: sum(splits[t].M_mm[p] for t in trials) for p in PHASES}
        duration = {p: sum(splits[t].T_s[p] for t in trials) for p in PHASES}
        out.append((metrics, PhaseSplit(travel, duration)))
    return out
