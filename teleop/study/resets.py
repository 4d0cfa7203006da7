"""The resets between legs as moves a person would make, and what M and T would be with them.

The protocol puts the instrument back in region A between legs at once: the reset adds to
neither M nor T, in either condition (`docs/study.md`). Counted as a move instead, each reset
is a straight controller stroke that brings the instrument from where the previous leg left it
to where the next leg starts: its length at the controller is the instrument's distance over
the motion scaling, its time a Fitts' law movement at the instrument (the operator model's mean
intercept and slope, the coarse width of `TaskWidths`), kept at the mapping's speed limit.
The session's first leg starts where the instrument already is: no reset.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from teleop.operators.participant import ParticipantParams, TaskWidths, fitts_time


@dataclasses.dataclass(frozen=True)
class ResetModel:
    """How a reset would be timed as a movement."""

    fitts_a_s: float = ParticipantParams().fitts_a_s
    fitts_b_s_per_bit: float = ParticipantParams().fitts_b_s_per_bit
    width_mm: float = TaskWidths().coarse_mm
    """Fitts' W at the instrument: region A is only roughly aimed at."""


DEFAULT_RESET_MODEL = ResetModel()


def reset_distances_mm(records: Sequence[dict]) -> dict[int, float]:
    """Per trial: how far (mm, at the instrument) its start moved the instrument from where the
    previous trial's last tick left it; 0 for the session's first trial."""
    out, last_tool = {}, None
    for record in records:
        kind = record.get("type")
        if kind == "trial_start":
            start = np.asarray(record["tool"]["position_mm"], float)
            out[record["trial"]] = 0.0 if last_tool is None else float(np.linalg.norm(start - last_tool))
            last_tool = start
        elif kind == "tick" and record.get("tool") is not None:
            last_tool = np.asarray(record["tool"]["position_mm"], float)
    return out


def reset_moves(
    records: Sequence[dict], scale: float, max_speed_mm_s: float, model: ResetModel = DEFAULT_RESET_MODEL
) -> dict[int, tuple[float, float]]:
    """Per trial: (controller mm, seconds) of its reset made as a move."""
    out = {}
    for trial, distance in reset_distances_mm(records).items():
        if distance <= 0:
            out[trial] = (0.0, 0.0)
            continue
        duration = fitts_time(distance, model.width_mm, model.fitts_a_s, model.fitts_b_s_per_bit)
        duration = max(duration, 1.875 * distance / max_speed_mm_s)  # minimum jerk's peak speed in the limit
        out[trial] = (distance / scale, duration)
    return out
