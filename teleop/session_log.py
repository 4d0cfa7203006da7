"""The session log: one JSON object per line, written as the session goes, and its metrics.

Records (each has "type"):

- "header": the session's configuration, once at the top, with its "timebase": "wall" (a live
  device: T is the person's wall-clock time) or "session" (a simulated clock);
- "trial_start": {"trial", "t", "wall_s", "source", "target", "mode", "tool", "ring_mm",
  "ring_wxyz"} (mode "semi" or "manual");
- "tick": {"trial", "t", "wall_s", "mode", "hold_reason", "controller" (the sample the tick used, or
  null: {"t", "position_mm", "orientation_wxyz", "clutch", "grip", "request_auto"}), "age_s",
  "tool" (the instrument's command: "position_mm", "angles_deg", "jaw_deg"), "tip_mm",
  "ring_mm", "d_mm", "angle_deg", "action", "latency_ms", "override_mm", "override_deg",
  "raw_override_mm", "events"};
- "trial_end": {"trial", "t", "wall_s", "success", "reason", "T_s", "session_s", "M_mm"};
- "display": the window's figures: {"event": "first frame", "since_launch_s"} once, and per
  trial {"trial", "frames", "worst_frame_gap_s", "real_time_factor", "behind_s", ...}.

Times "t" are session seconds (simulated time, 20 ms a tick); a tick's "t" is its start.
"wall_s" is wall-clock seconds since the session began. T comes from the header's timebase:
"wall_s" for a live session, "t" otherwise; "session_s" is the trial's session time. The writer
flushes whenever a second of session time or of wall time has passed since the last flush,
so a killed session loses at most its last second. M (controller travel, mm) and T
(completion time, s) are pure functions of the records.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pathlib
import time
from collections.abc import Iterable, Sequence

import numpy as np

LOG_FORMAT = 1


def _plain(value):
    """JSON-able form of numpy scalars and arrays (json.dumps's `default`)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.asdict(value)
    raise TypeError(f"not JSON-able: {type(value).__name__}")


class SessionLog:
    """Writes records to a new JSONL file, flushing at least every `flush_s` (session or wall) seconds.

    The file is created exclusively: an existing file (another session's log, the log being
    replayed) is never overwritten; FileExistsError names it.
    """

    def __init__(self, path: str | pathlib.Path, flush_s: float = 1.0):
        self.path = pathlib.Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._file = self.path.open("x", encoding="utf-8")
        except FileExistsError:
            raise FileExistsError(
                f"session log {self.path} already exists; choose another --log (nothing was overwritten)"
            ) from None
        self._flush_s = flush_s
        self._last_flush_wall = time.monotonic()
        self._last_flush_t: float | None = None

    def write(self, record: dict) -> None:
        """Writes one record; flushes to the OS if a flush interval has passed."""
        self._file.write(json.dumps(record, default=_plain, separators=(",", ":")) + "\n")
        t = record.get("t")
        now = time.monotonic()
        if self._last_flush_t is None and isinstance(t, int | float):
            self._last_flush_t = float(t)
        due_t = (
            isinstance(t, int | float) and self._last_flush_t is not None and t - self._last_flush_t >= self._flush_s
        )
        if due_t or now - self._last_flush_wall >= self._flush_s or record.get("type") != "tick":
            self.flush()
            if isinstance(t, int | float):
                self._last_flush_t = float(t)

    def flush(self) -> None:
        """Hands everything written so far to the OS (it survives a kill of this process)."""
        if not self._file.closed:
            self._file.flush()
            self._last_flush_wall = time.monotonic()

    def close(self) -> None:
        """Flushes and closes the file; safe to call twice."""
        if not self._file.closed:
            self._file.flush()
            self._file.close()

    def __enter__(self) -> SessionLog:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


def read_log(path: str | pathlib.Path) -> list[dict]:
    """The records of a session log; a last line cut short by a kill is skipped.

    Raises:
        FileNotFoundError: if there is no such file.
        ValueError: naming the file and line, if a line before the last is not JSON.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"session log {path}: no such file")
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as error:
        raise ValueError(f"session log {path}: not UTF-8 text ({error.reason} at byte {error.start})") from None
    records = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            if number == len(lines):
                break  # the line being written when the session was killed
            raise ValueError(f"session log {path}: line {number} is not JSON") from None
        problem = _record_problem(record)
        if problem:
            raise ValueError(f"session log {path}: line {number}: {problem}")
        records.append(record)
    return records


def _record_problem(record) -> str | None:
    """What is wrong with a log record's shape (the fields the readers rely on), or None."""
    if not isinstance(record, dict):
        return f"expected a JSON object, got {type(record).__name__}"
    if not isinstance(record.get("type"), str):
        return "no record type"
    for key in ("t", "wall_s", "trial"):
        value = record.get(key)
        if value is not None and not (isinstance(value, int | float) and not isinstance(value, bool)):
            return f"{key} must be a number, got {value!r}"
    if record["type"] == "tick":
        if not isinstance(record.get("t"), int | float):
            return "a tick without its time t"
        controller = record.get("controller")
        if controller is not None and not isinstance(controller, dict):
            return f"controller must be an object or null, got {controller!r}"
        if isinstance(controller, dict) and controller.get("position_mm") is not None:
            position = controller["position_mm"]
            if not (isinstance(position, list) and len(position) == 3 and all(_is_number(v) for v in position)):
                return f"controller position_mm must be 3 numbers, got {position!r}"
        if not isinstance(record.get("events", []), list):
            return "events must be a list"
    if record["type"] in ("tick", "trial_start"):
        problem = _pose_problem(record)
        if problem is not None:
            return problem
    return None


def _is_point(value) -> bool:
    return type(value) is list and len(value) == 3 and all(type(v) in _NUMBERS for v in value)


def _pose_problem(record: dict) -> str | None:
    """What is wrong with a tick's or trial start's ring and tool fields, where present (the study reads them)."""
    if record.get("ring_mm") is not None and not _is_point(record["ring_mm"]):
        return f"ring_mm must be 3 numbers, got {record['ring_mm']!r}"
    tool = record.get("tool")
    if tool is None:
        return None
    if not isinstance(tool, dict):
        return f"tool must be an object, got {tool!r}"
    if tool.get("position_mm") is not None and not _is_point(tool["position_mm"]):
        return f"tool position_mm must be 3 numbers, got {tool['position_mm']!r}"
    if tool.get("jaw_deg") is not None and not _is_number(tool["jaw_deg"]):
        return f"tool jaw_deg must be a number, got {tool['jaw_deg']!r}"
    return None


_NUMBERS = (int, float)
"""The exact types of JSON numbers as `json` reads them (bool is not one of them)."""


def _is_number(value) -> bool:
    return type(value) in _NUMBERS or (isinstance(value, int | float) and not isinstance(value, bool))


# ---------------------------------------------------------------------------------------
# Metrics
# ---------------------------------------------------------------------------------------
def default_log_path(folder: str | pathlib.Path = "runs/teleop") -> pathlib.Path:
    """A new session log's name in `folder`: the start time and this process's id, unique among
    sessions started at once (`SessionLog` creates it exclusively)."""
    return pathlib.Path(folder) / f"{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}.jsonl"


TRAVEL_DEADBAND_MM = 0.5
"""M's deadband: a controller position counts once it is this far from the last counted one.

Tracking jitter (0.002-0.025 mm per frame at rest for the webcam, more in motion) would
otherwise add to M along every second of the session; a hand's real motion moves the point
out of the deadband within a frame or two, and straight strokes keep their length exactly.
"""


def controller_steps_mm(records: Iterable[dict], min_step_mm: float = TRAVEL_DEADBAND_MM) -> list[float]:
    """Per tick record, in order: the controller step (mm) it adds to M (0 where none counts).

    The positions are the device's filtered ones, as the session used them. Consecutive
    positions are joined by straight lines (across a dropout too: the hand went at least that
    far). A position counts only once it is `min_step_mm` from the last counted one
    (`TRAVEL_DEADBAND_MM`), which keeps tracking jitter out of M; 0 counts every step.
    """
    steps, last = [], None
    for record in records:
        if record.get("type") != "tick":
            continue
        step = 0.0
        controller = record.get("controller")
        if controller and controller.get("position_mm") is not None:
            position = [float(v) for v in controller["position_mm"]]
            if last is None:
                last = position
            else:
                distance = math.dist(position, last)
                if distance >= min_step_mm:
                    step, last = distance, position
        steps.append(step)
    return steps


def controller_travel_mm(records: Iterable[dict], min_step_mm: float = TRAVEL_DEADBAND_MM) -> float:
    """M: the length of the controller's path (mm) over the tick records (`controller_steps_mm`)."""
    return sum(controller_steps_mm(records, min_step_mm))


@dataclasses.dataclass(frozen=True)
class TrialMetrics:
    """A trial's outcome as the log tells it."""

    trial: int
    """Index of the trial in the session (0 first)."""
    source: int | None
    """Position the ring started on (None: where the previous trial left it)."""
    target: int
    """Position the ring had to reach."""
    mode: str
    """"semi" (the policy could drive) or "manual"."""
    success: bool
    """The ring ended on the target peg, released."""
    T_s: float | None
    """Completion time: from the trial's start to the ring resting on the target peg, on the log's
    timebase (wall clock for a live session; None: failed)."""
    M_mm: float
    """Controller travel during the trial."""
    duration_s: float
    """Session time the trial took, success or not."""


def trial_records(records: Sequence[dict], trial: int) -> list[dict]:
    """The records of one trial."""
    return [r for r in records if r.get("trial") == trial]


def records_by_trial(records: Sequence[dict]) -> dict[int, list[dict]]:
    """Every trial's records, in one pass over the log."""
    out: dict[int, list[dict]] = {}
    for record in records:
        trial = record.get("trial")
        if trial is not None:
            out.setdefault(trial, []).append(record)
    return out


def trial_metrics(records: Sequence[dict], min_step_mm: float = TRAVEL_DEADBAND_MM) -> list[TrialMetrics]:
    """M, T and success of every trial in a log, computed from its records alone.

    A trial without a "trial_end" record (a killed session) is reported as failed, with the
    time and travel up to its last tick.
    """
    metrics = []
    header = next((r for r in records if r.get("type") == "header"), {})
    clock = "wall_s" if header.get("timebase") == "wall" else "t"
    starts = [r for r in records if r.get("type") == "trial_start"]
    by_trial = records_by_trial(records)
    for start in starts:
        index = start["trial"]
        rows = by_trial.get(index, [])
        ticks = [r for r in rows if r.get("type") == "tick"]
        end = next((r for r in rows if r.get("type") == "trial_end"), None)
        success = bool(end and end.get("success"))
        last = end or (ticks[-1] if ticks else start)
        duration = float(last["t"] - start["t"])
        elapsed = float(last[clock] - start[clock])
        metrics.append(
            TrialMetrics(
                trial=index,
                source=start.get("source"),
                target=start["target"],
                mode=start.get("mode", "semi"),
                success=success,
                T_s=elapsed if success else None,
                M_mm=controller_travel_mm(ticks, min_step_mm),
                duration_s=duration,
            )
        )
    return metrics


def override_latencies(records: Sequence[dict], threshold_mm: float) -> list[dict]:
    """For each override event: how long after the raw controller crossed the threshold it came.

    The raw controller's distance from the override reference ("raw_override_mm", logged each
    tick) first exceeds `threshold_mm` at some tick; the override event (detected on the
    filtered pose) follows. Motion onset is the first tick at which the raw distance is above
    zero in the same stretch.

    Returns:
        One dict per override: {"t", "after_crossing_s", "after_onset_s", "ticks_after_crossing"};
        a latency is None if the stretch before the override has no such tick (a rotation override).
    """
    ticks = [r for r in records if r.get("type") == "tick"]
    results = []
    stretch_start = 0
    for i, tick in enumerate(ticks):
        events = tick.get("events", ())
        resumed = any(e in ("auto", "handover", "auto looping", "auto gave up", "recovered") for e in events)
        if resumed and "override" not in events:
            stretch_start = i
        if "override" not in events:
            continue
        window = ticks[stretch_start : i + 1]
        crossing = next((k for k, r in enumerate(window) if r.get("raw_override_mm", 0.0) > threshold_mm), None)
        onset = next((k for k, r in enumerate(window) if r.get("raw_override_mm", 0.0) > 1e-9), None)
        results.append(
            {
                "t": tick["t"],
                "after_crossing_s": None if crossing is None else tick["t"] - window[crossing]["t"],
                "after_onset_s": None if onset is None else tick["t"] - window[onset]["t"],
                "ticks_after_crossing": None if crossing is None else len(window) - 1 - crossing,
            }
        )
        stretch_start = i + 1
    return results


def summarize(metrics: Sequence[TrialMetrics]) -> dict:
    """Means of M and T (successful trials) and the success rate, per mode."""
    summary = {}
    for mode in sorted({m.mode for m in metrics}):
        rows = [m for m in metrics if m.mode == mode]
        done = [m for m in rows if m.success]
        summary[mode] = {
            "trials": len(rows),
            "success_rate": len(done) / len(rows),
            "M_mm": float(np.mean([m.M_mm for m in done])) if done else math.nan,
            "T_s": float(np.mean([m.T_s for m in done])) if done else math.nan,
        }
    return summary
