"""A camera frame and the protocol of the things that deliver them (cameras, recordings)."""

from __future__ import annotations

import dataclasses
from typing import Protocol

import numpy as np

from teleop.devices.tracking import CameraIntrinsics


@dataclasses.dataclass(frozen=True)
class Frame:
    """One camera frame."""

    color: np.ndarray
    """(H, W, 3) uint8 BGR."""
    depth: np.ndarray | None
    """(H, W) depth aligned to `color`, in units of `intrinsics.depth_scale_mm`; None without depth."""
    timestamp_s: float
    """Capture time on the controller's clock (the host's `time.monotonic` when it arrived), s."""
    intrinsics: CameraIntrinsics
    """The colour camera's intrinsics."""


class FrameSource(Protocol):
    """Where frames come from: `open`, `read` repeatedly, `close`."""

    name: str

    def open(self) -> None:
        """Starts the camera; raises DeviceError naming it if it cannot."""

    def read(self, timeout_s: float) -> Frame | None:
        """The next frame, or None if none arrived within `timeout_s`; DeviceError if the camera failed."""

    def close(self) -> None:
        """Stops the camera; safe to call twice."""
