"""Replay of a recorded session: the controller samples of a session log, with their timing.

Each tick record of a log holds the sample the runtime used (or null) and its age. The replay
returns, at replay time tau after `connect`, the sample of the last recorded tick at most tau
after the recording's first tick, stamped so that its age is the recorded one. A session that
ticks like the recorded one therefore sees the same samples with the same ages: dropouts,
stale stretches and all. After the last record the last sample stays (and goes stale).
"""

from __future__ import annotations

import bisect
import pathlib
import time
from collections.abc import Callable

import numpy as np

from teleop.devices.base import ControllerSample, Device, DeviceError
from teleop.session_log import read_log


def _sample(controller: dict, timestamp_s: float) -> ControllerSample:
    position = controller.get("position_mm")
    orientation = controller.get("orientation_wxyz")
    return ControllerSample(
        timestamp_s=timestamp_s,
        position_mm=None if position is None else np.asarray(position, float),
        orientation_wxyz=None if orientation is None else np.asarray(orientation, float),
        clutch=bool(controller.get("clutch", False)),
        grip=float(controller.get("grip", 0.0)),
        request_auto=bool(controller.get("request_auto", False)),
        fault=controller.get("fault"),
    )


class ReplayDevice(Device):
    """Replays a session log's controller samples.

    Args:
        path: the session log (JSONL).
        clock: the clock of the replaying session (its `SimulatedClock` headless).
        trial: replay only this trial's ticks (None: the whole log).
    """

    name = "replay"

    def __init__(self, path: str | pathlib.Path, clock: Callable[[], float] = time.monotonic, trial: int | None = None):
        self.path = pathlib.Path(path)
        self.clock = clock
        self.trial = trial
        self._times: list[float] = []
        self._entries: list[tuple[dict | None, float]] = []
        self._start_s: float | None = None

    def connect(self) -> None:
        """Reads the log; raises DeviceError naming it if it is missing or holds no ticks."""
        try:
            records = read_log(self.path)
        except FileNotFoundError:
            raise DeviceError(f"session log {self.path} not found") from None
        except ValueError as error:
            raise DeviceError(str(error)) from None
        ticks = [r for r in records if r.get("type") == "tick" and (self.trial is None or r.get("trial") == self.trial)]
        if not ticks:
            which = "" if self.trial is None else f" of trial {self.trial}"
            raise DeviceError(f"session log {self.path} has no ticks{which} to replay")
        t0 = float(ticks[0]["t"])
        self._times = [float(r["t"]) - t0 for r in ticks]
        self._entries = [(r.get("controller"), float(r.get("age_s") or 0.0)) for r in ticks]
        self._start_s = self.clock()

    @property
    def duration_s(self) -> float:
        """Replay time of the last recorded tick."""
        return self._times[-1] if self._times else 0.0

    def latest(self) -> ControllerSample | None:
        """The recorded sample for the current replay time (None where the recording had none)."""
        if self._start_s is None:
            raise DeviceError(f"session log {self.path}: replay not connected")
        now = self.clock()
        index = bisect.bisect_right(self._times, now - self._start_s + 1e-9) - 1
        if index < 0:
            return None
        controller, age = self._entries[index]
        if controller is None:
            return None
        return _sample(controller, self._start_s + self._times[index] - age)

    def close(self) -> None:
        """Forgets the replay position."""
        self._start_s = None
