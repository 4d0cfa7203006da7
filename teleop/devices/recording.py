"""Recorded camera input as a frame source: a video clip, or an RGB-D recording folder.

A recording plays at its own pace: each frame is delivered when its recorded time comes on
the controller's clock (the first frame at once), so a recorded demonstration drives a
session as the live camera did. A reader that falls behind skips frames, as a live camera
drops them. At the end the source raises `EndOfRecordingError` (the session ends), or starts over
when asked to loop.

- `VideoClip`: a video file (mp4, avi, ...) through `cv2.VideoCapture`; frame times from the
  container (`CAP_PROP_POS_MSEC`), colour only: the webcam controller's source.
- `RgbdRecording`: a folder of colour and aligned depth frames, the handheld's source
  without its depth camera; `RgbdRecordingWriter` writes one. The layout:

      intrinsics.json      the colour camera's `CameraIntrinsics` (depth aligned to it)
      frames.csv           index,timestamp_s: one row per frame, times from 0
      color/000000.png     8-bit BGR
      depth/000000.png     16-bit, in units of the intrinsics' depth_scale_mm
"""

from __future__ import annotations

import csv
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from teleop.devices.base import DeviceError, EndOfRecordingError
from teleop.devices.frames import Frame
from teleop.devices.tracking import CameraIntrinsics

VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov", ".webm", ".m4v", ".mpg", ".mpeg")
"""File endings taken for recorded clips (anything else is handed to `cv2.VideoCapture` as live)."""


def is_video_clip(camera: int | str) -> bool:
    """Whether `camera` names a recorded video file (not a device index, /dev/videoN or URL)."""
    if isinstance(camera, int) or "://" in str(camera):
        return False
    return Path(camera).suffix.lower() in VIDEO_SUFFIXES


class Playback:
    """Paces recorded frames to their recorded times on a clock.

    `due(t)` is the clock time at which a frame recorded at `t` (s from the recording's
    start) is shown: the first frame anchors the recording to the clock, and each loop
    continues the timeline.

    Args:
        clock: the controller's clock.
        sleep: how to wait (`time.sleep`).
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep):
        self.clock = clock
        self.sleep = sleep
        self._anchor_s: float | None = None
        self._loop_offset_s = 0.0
        self.dropped = 0
        """Frames skipped because the reader was behind by more than `late_s`."""

    def due(self, recorded_s: float) -> float:
        """The clock time of a frame recorded at `recorded_s` (the first call anchors the timeline)."""
        if self._anchor_s is None:
            self._anchor_s = self.clock() - recorded_s
        return self._anchor_s + self._loop_offset_s + recorded_s

    def start_over(self, length_s: float) -> None:
        """The recording starts again after `length_s` (its last frame's time plus one frame period)."""
        self._loop_offset_s += length_s

    def wait(self, recorded_s: float, timeout_s: float) -> bool:
        """Waits (at most `timeout_s`) until the frame is due; whether it is."""
        remaining = self.due(recorded_s) - self.clock()
        if remaining > 0:
            self.sleep(min(remaining, timeout_s))
        return self.due(recorded_s) - self.clock() <= 1e-4

    def is_late(self, recorded_s: float, late_s: float) -> bool:
        """Whether the frame is more than `late_s` overdue (a live camera would have dropped it)."""
        return self.clock() - self.due(recorded_s) > late_s


class _RecordedSource:
    """What the two recordings share: pacing, dropping late frames, the end or a loop.

    Subclasses open the recording (`_open`, returning the frame period) and read frames in
    order (`_next`, returning (recorded time, colour, depth) or None at the end; `_rewind`).
    """

    name = "recording"
    recorded = True
    """A recording drives the session: it starts with the device, without waiting for a person."""

    def __init__(self, clock: Callable[[], float], loop: bool, sleep: Callable[[float], None]):
        self.clock = clock
        self.loop = loop
        self.playback = Playback(clock, sleep)
        self.frames_read = 0
        self._period_s = 1.0 / 30.0
        self._pending: tuple[float, np.ndarray, np.ndarray | None] | None = None
        self._last_recorded_s = 0.0
        self._is_open = False

    def _open(self) -> float:
        raise NotImplementedError

    def _next(self) -> tuple[float, np.ndarray, np.ndarray | None] | None:
        raise NotImplementedError

    def _rewind(self) -> None:
        raise NotImplementedError

    def _intrinsics(self) -> CameraIntrinsics:
        raise NotImplementedError

    def open(self) -> None:
        """Opens the recording; DeviceError names it if it is missing, empty or of the wrong size.

        A source that played to its end stays ended (the reader's reconnect does not replay it).
        """
        if self._is_open:
            return
        if self.frames_read and not self.loop:
            raise EndOfRecordingError(f"end of {self.name}")
        self._period_s = self._open()
        self._pending = self._next()
        if self._pending is None:
            raise DeviceError(f"{self.name} holds no frames")
        self._is_open = True

    def _advance(self) -> tuple[float, np.ndarray, np.ndarray | None]:
        """The next frame, looping or raising EndOfRecordingError at the end."""
        entry = self._next()
        if entry is None:
            if not self.loop:
                played = f"{self.frames_read} frames, {self._last_recorded_s:.1f} s"
                raise EndOfRecordingError(f"end of {self.name} ({played})")
            self.playback.start_over(self._last_recorded_s + self._period_s)
            self._rewind()
            entry = self._next()
            if entry is None:
                raise DeviceError(f"{self.name} could not be read again from its start")
        return entry

    def read(self, timeout_s: float) -> Frame | None:
        """The next frame once its time has come (None if it is not due within `timeout_s`).

        Raises EndOfRecordingError after the last frame (unless looping); DeviceError if it cannot be read.
        """
        if not self._is_open:
            raise DeviceError(f"{self.name} is not open")
        if self._pending is None:
            self._pending = self._advance()
        # Behind by more than two frames: skip to the newest due frame, as a live camera drops them.
        while self.playback.is_late(self._pending[0], 2.0 * self._period_s):
            following = self._advance()
            self.playback.dropped += 1
            self._last_recorded_s = self._pending[0]
            self.frames_read += 1
            self._pending = following
        recorded_s, color, depth = self._pending
        if not self.playback.wait(recorded_s, timeout_s):
            return None
        self._pending = None
        self._last_recorded_s = recorded_s
        self.frames_read += 1
        return Frame(color=color, depth=depth, timestamp_s=self.playback.due(recorded_s), intrinsics=self._intrinsics())

    def close(self) -> None:
        """Closes the recording; safe to call twice."""
        self._is_open = False


class VideoClip(_RecordedSource):
    """A recorded video file, played at its own frame rate (colour frames, for the webcam controller).

    Args:
        path: the video file.
        intrinsics: the intrinsics of the camera that recorded it (their size must match the video's).
        clock: the controller's clock.
        loop: start over at the end instead of ending the session.
        sleep: how to wait for a frame's time (`time.sleep`).
    """

    def __init__(
        self,
        path: str | Path,
        intrinsics: CameraIntrinsics,
        clock: Callable[[], float] = time.monotonic,
        loop: bool = False,
        sleep: Callable[[float], None] = time.sleep,
    ):
        super().__init__(clock, loop, sleep)
        self.path = Path(path)
        self.intrinsics = intrinsics
        self.name = f"video {self.path}"
        self.fps = 0.0
        self.frame_count = 0
        self._capture: cv2.VideoCapture | None = None
        self._index = 0

    def _intrinsics(self) -> CameraIntrinsics:
        return self.intrinsics

    def _open(self) -> float:
        if not self.path.is_file():
            raise DeviceError(f"{self.name} not found")
        capture = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)
        if not capture.isOpened():
            capture.release()
            raise DeviceError(f"{self.name} could not be opened (not a video OpenCV can decode)")
        self._capture = capture
        self.fps = float(capture.get(cv2.CAP_PROP_FPS) or 0.0)
        self.frame_count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        self._index = 0
        return 1.0 / self.fps if self.fps > 0 else 1.0 / 30.0

    def _next(self) -> tuple[float, np.ndarray, None] | None:
        ok, image = self._capture.read()
        if not ok or image is None:
            return None
        if image.shape[:2] != (self.intrinsics.height, self.intrinsics.width):
            raise DeviceError(
                f"{self.name} holds {image.shape[1]}x{image.shape[0]} frames, the intrinsics are for "
                f"{self.intrinsics.width}x{self.intrinsics.height}"
            )
        if image.ndim == 2:
            image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        # The container's presentation time of this frame; index / fps where it gives none.
        recorded_s = float(self._capture.get(cv2.CAP_PROP_POS_MSEC)) / 1e3
        if recorded_s <= 0.0 and self._index > 0:
            recorded_s = self._index * (1.0 / self.fps if self.fps > 0 else 1.0 / 30.0)
        self._index += 1
        return recorded_s, image, None

    def _rewind(self) -> None:
        self._capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
        self._index = 0

    def describe(self) -> str:
        """One line: the clip, its rate and length, and what happens at its end (valid once open)."""
        length = f", {self.frame_count / self.fps:.1f} s" if self.fps > 0 and self.frame_count > 0 else ""
        end = "loops" if self.loop else "the session ends at its end"
        return f"recorded clip {self.path} ({self.fps:.1f} fps{length}; {end})"

    def close(self) -> None:
        """Releases the file; safe to call twice."""
        super().close()
        if self._capture is not None:
            self._capture.release()
            self._capture = None


class RgbdRecording(_RecordedSource):
    """A recorded RGB-D folder (see the module's docstring), played at its own pace: the handheld's frames.

    Args:
        folder: the recording.
        clock: the controller's clock.
        loop: start over at the end instead of ending the session.
        sleep: how to wait for a frame's time (`time.sleep`).
    """

    def __init__(
        self,
        folder: str | Path,
        clock: Callable[[], float] = time.monotonic,
        loop: bool = False,
        sleep: Callable[[float], None] = time.sleep,
    ):
        super().__init__(clock, loop, sleep)
        self.folder = Path(folder)
        self.name = f"RGB-D recording {self.folder}"
        self.intrinsics: CameraIntrinsics | None = None
        self.times_s: list[float] = []
        self._index = 0

    def _intrinsics(self) -> CameraIntrinsics:
        return self.intrinsics

    def _open(self) -> float:
        if not self.folder.is_dir():
            raise DeviceError(f"{self.name} not found (expected a folder)")
        try:
            self.intrinsics = CameraIntrinsics.from_json(self.folder / "intrinsics.json")
        except ValueError as error:
            raise DeviceError(f"{self.name}: {error}") from None
        self.times_s = _read_frame_times(self.folder / "frames.csv")
        self._index = 0
        if len(self.times_s) > 1:
            return float(np.median(np.diff(self.times_s)))
        return 1.0 / 30.0

    def _next(self) -> tuple[float, np.ndarray, np.ndarray] | None:
        if self._index >= len(self.times_s):
            return None
        index = self._index
        color = cv2.imread(str(self.folder / "color" / f"{index:06d}.png"), cv2.IMREAD_COLOR)
        depth = cv2.imread(str(self.folder / "depth" / f"{index:06d}.png"), cv2.IMREAD_UNCHANGED)
        size = (self.intrinsics.height, self.intrinsics.width)
        if color is None or depth is None:
            raise DeviceError(f"{self.name}: frame {index} is missing or unreadable (color/ or depth/{index:06d}.png)")
        if color.shape[:2] != size or depth.shape != size or depth.dtype != np.uint16:
            raise DeviceError(
                f"{self.name}: frame {index} is not {size[1]}x{size[0]} colour with 16-bit depth "
                f"(colour {color.shape}, depth {depth.dtype} {depth.shape})"
            )
        self._index += 1
        return self.times_s[index], color, depth

    def _rewind(self) -> None:
        self._index = 0

    def describe(self) -> str:
        """One line: the recording, its length and what happens at its end (valid once open)."""
        end = "loops" if self.loop else "the session ends at its end"
        length = self.times_s[-1] if self.times_s else 0.0
        return f"recorded RGB-D frames {self.folder} ({len(self.times_s)} frames, {length:.1f} s; {end})"


def _read_frame_times(path: Path) -> list[float]:
    """frames.csv's timestamps, checked: one row per index from 0, finite, increasing."""
    try:
        rows = list(csv.DictReader(path.read_text().splitlines()))
    except FileNotFoundError:
        raise DeviceError(f"RGB-D recording: {path} not found") from None
    except (OSError, UnicodeDecodeError) as error:
        raise DeviceError(f"RGB-D recording: {path} is not readable ({error})") from None
    times = []
    for line, row in enumerate(rows, start=2):
        try:
            index, timestamp = int(row["index"]), float(row["timestamp_s"])
        except (KeyError, TypeError, ValueError):
            raise DeviceError(f"RGB-D recording: {path} line {line}: expected index,timestamp_s") from None
        if index != len(times) or not np.isfinite(timestamp) or (times and timestamp <= times[-1]):
            raise DeviceError(f"RGB-D recording: {path} line {line}: indices must count from 0, times increase")
        times.append(timestamp)
    if not times:
        raise DeviceError(f"RGB-D recording: {path} lists no frames")
    return times


class RgbdRecordingWriter:
    """Writes an RGB-D recording folder that `RgbdRecording` plays (from a RealSense, a simulation, a test).

    Args:
        folder: the folder to create; refused if it already holds a recording.
        intrinsics: the colour camera's intrinsics (depth aligned to it).
    """

    def __init__(self, folder: str | Path, intrinsics: CameraIntrinsics):
        self.folder = Path(folder)
        if (self.folder / "frames.csv").exists():
            raise DeviceError(f"{self.folder} already holds a recording; choose another folder")
        (self.folder / "color").mkdir(parents=True, exist_ok=True)
        (self.folder / "depth").mkdir(exist_ok=True)
        intrinsics.to_json(self.folder / "intrinsics.json")
        self.intrinsics = intrinsics
        self.times_s: list[float] = []

    def add(self, color: np.ndarray, depth: np.ndarray, timestamp_s: float) -> None:
        """Appends one frame: (H, W, 3) uint8 BGR and its (H, W) uint16 depth, at `timestamp_s`."""
        size = (self.intrinsics.height, self.intrinsics.width)
        if color.shape != (*size, 3) or color.dtype != np.uint8 or depth.shape != size or depth.dtype != np.uint16:
            raise ValueError(f"add: expected {size} uint8 BGR and uint16 depth, got {color.shape}, {depth.shape}")
        if self.times_s and timestamp_s <= self.times_s[-1]:
            raise ValueError(f"add: timestamps must increase ({timestamp_s} after {self.times_s[-1]})")
        index = len(self.times_s)
        cv2.imwrite(str(self.folder / "color" / f"{index:06d}.png"), color)
        cv2.imwrite(str(self.folder / "depth" / f"{index:06d}.png"), depth)
        self.times_s.append(float(timestamp_s))

    def close(self) -> None:
        """Writes frames.csv (times from the first frame's): the recording is complete."""
        start = self.times_s[0] if self.times_s else 0.0
        lines = ["index,timestamp_s", *(f"{i},{t - start:.6f}" for i, t in enumerate(self.times_s))]
        (self.folder / "frames.csv").write_text("\n".join(lines) + "\n")

    def __enter__(self) -> RgbdRecordingWriter:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
