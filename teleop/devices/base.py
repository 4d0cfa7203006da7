"""The device interface: what every input device of the runtime returns, and its lifecycle.

A device never holds the simulation. It produces `ControllerSample`s (plain data, in the
controller's own frame and units); mapping a sample onto the instrument is a separate, pure
step (`teleop.mapping`). Devices with a reader thread guard their latest sample with a lock
and stop the thread in `close`.
"""

from __future__ import annotations

import abc
import dataclasses

import numpy as np


class DeviceError(RuntimeError):
    """A device cannot be opened or read (missing camera, serial port, input node...).

    The message is one line and names the device or path, for example
    "IMU serial port /dev/ttyUSB0 not found".
    """


class EndOfRecordingError(DeviceError):
    """A recorded source (a video clip, an RGB-D recording) has played to its end: the session ends.

    The message names the source, for example "end of video clip.mp4 (450 frames, 15.0 s)".
    """


@dataclasses.dataclass(frozen=True)
class ControllerSample:
    """One reading of the handheld controller (or of a device standing in for it)."""

    timestamp_s: float
    """Capture time on the `time.monotonic()` clock (or the replayed session's clock), s."""
    position_mm: np.ndarray | None
    """(3,) tool-tip position in the controller's frame, mm; None while the marker is lost."""
    orientation_wxyz: np.ndarray | None
    """(4,) unit quaternion of the controller in its frame; None while orientation is unavailable."""
    clutch: bool = False
    """The clutch (foot pedal) is pressed: the instrument holds while the hand repositions."""
    grip: float = 0.0
    """Jaw command in [0, 1]: 0 open, 1 closed."""
    request_auto: bool = False
    """An event (pedal tap, key) asking to hand control back to the policy (AUTO)."""
    fault: str | None = None
    """The device's own account of why the position or orientation is missing (for example
    "camera lost: camera 0 stopped delivering frames"); None when it has no more to say."""

    def __post_init__(self):
        if self.position_mm is not None:
            position = np.asarray(self.position_mm, dtype=np.float64)
            if position.shape != (3,) or not np.all(np.isfinite(position)):
                raise ValueError(f"position_mm: expected 3 finite values, got {self.position_mm!r}")
            object.__setattr__(self, "position_mm", position)
        if self.orientation_wxyz is not None:
            quat = np.asarray(self.orientation_wxyz, dtype=np.float64)
            norm = np.linalg.norm(quat) if quat.shape == (4,) else 0.0
            if quat.shape != (4,) or not np.isfinite(norm) or norm < 1e-9:
                raise ValueError(f"orientation_wxyz: expected a non-zero quaternion, got {self.orientation_wxyz!r}")
            object.__setattr__(self, "orientation_wxyz", quat / norm)
        if not 0.0 <= self.grip <= 1.0:
            raise ValueError(f"grip: must be in [0, 1], got {self.grip}")


class Device(abc.ABC):
    """An input device: `connect`, then `latest()` as often as the runtime ticks, then `close`.

    Use it as a context manager. `latest` never blocks: it returns the newest sample (which
    may be old; the runtime checks its age) or None if nothing has arrived yet.
    """

    name: str = "device"

    def connect(self) -> None:  # noqa: B027 (optional hook: most devices have nothing to open)
        """Opens the hardware (or file); raises DeviceError naming what is missing."""

    @abc.abstractmethod
    def latest(self) -> ControllerSample | None:
        """The newest sample, or None before the first one."""

    def close(self) -> None:  # noqa: B027 (optional hook)
        """Releases the hardware and stops any reader thread; safe to call twice."""

    @property
    def finished(self) -> str | None:
        """Why the device's input has ended for good (a recording played to its end), or None while it runs.

        A session ends its trial when this is set (`teleop.runtime.Session`).
        """
        return None

    def __enter__(self) -> Device:
        self.connect()
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
