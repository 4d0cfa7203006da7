"""The foot pedal: the clutch (and optionally the AUTO request) from Linux input events.

USB foot switches show up as keyboards: `/dev/input/eventN` nodes sending EV_KEY events
(value 1 down, 0 up, 2 auto-repeat). `EvdevPedal` reads one with the `evdev` package (the
`hardware` extra) on a reader thread; its event handling, `handle_key_event`, is pure, so
tests feed it events without a device. Users without a pedal use a key instead
(`teleop.devices.keyboard.KeyCommands`, the devices' default when no pedal is given).

If the pedal fails while running (unplugged) the clutch reads as pressed, so the instrument
holds, and the error is recorded; the reader reopens the node when it returns.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import logging
import select
import threading
import time

from teleop.devices.base import DeviceError

logger = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class PedalState:
    """What the pedal says now."""

    clutch: bool
    """The clutch pedal is down (or the pedal failed: hold)."""
    request_auto: bool
    """AUTO was requested since the last `state()` (reported once)."""
    error: str | None = None
    """The last I/O error while the pedal is down; None while it works."""


def _evdev_code(key: int | str) -> int:
    if isinstance(key, int):
        return key
    try:
        from evdev import ecodes
    except ImportError:
        raise DeviceError(
            f"foot pedal key {key!r} by name needs the evdev package: pip install 'mjx-peg[hardware]'"
        ) from None
    if key not in ecodes.ecodes:
        raise DeviceError(f"foot pedal key {key!r} is not an evdev key name (e.g. 'KEY_B', 'BTN_LEFT')")
    return ecodes.ecodes[key]


class EvdevPedal:
    """A foot pedal on a Linux input event node, read on a thread with `evdev`.

    Args:
        path: the node, e.g. "/dev/input/event5" (see `python -m evdev.evtest`), or a stable
            "/dev/input/by-id/..." link.
        clutch_key: the key the clutch pedal sends: an evdev name ("KEY_B") or code.
        auto_key: the key that requests AUTO (a second pedal), or None.
        tap_for_auto_s: if set, a clutch press released within this many seconds also
            requests AUTO (for single-pedal switches).
        grab: take the node exclusively, so the pedal's key does not also type into other windows.
        reconnect_interval_s: after a failure, how often to try reopening the node.
    """

    def __init__(
        self,
        path: str,
        clutch_key: int | str = "KEY_B",
        auto_key: int | str | None = None,
        tap_for_auto_s: float | None = None,
        grab: bool = False,
        reconnect_interval_s: float = 0.5,
    ):
        if tap_for_auto_s is not None and not tap_for_auto_s > 0:
            raise ValueError(f"tap_for_auto_s: must be positive, got {tap_for_auto_s}")
        self.path = path
        self.clutch_key = clutch_key
        self.auto_key = auto_key
        self.tap_for_auto_s = tap_for_auto_s
        self.grab = grab
        self.reconnect_interval_s = reconnect_interval_s
        self._clutch_code = clutch_key if isinstance(clutch_key, int) else None
        self._auto_code = auto_key if isinstance(auto_key, int) else None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._device = None
        self._clutch = False
        self._pressed_at_s: float | None = None
        self._auto_requested = False
        self._error: str | None = None

    # --- pure event handling ---

    def handle_key_event(self, code: int, value: int, time_s: float) -> None:
        """One EV_KEY event: `value` 1 down, 0 up, 2 auto-repeat, at `time_s` (s)."""
        with self._lock:
            if code == self._clutch_code:
                if value == 1:
                    self._clutch, self._pressed_at_s = True, time_s
                elif value == 0:
                    tapped = self._pressed_at_s is not None and time_s - self._pressed_at_s <= (
                        self.tap_for_auto_s or -1.0
                    )
                    self._clutch, self._pressed_at_s = False, None
                    self._auto_requested |= tapped
            elif code == self._auto_code and value == 1:
                self._auto_requested = True

    def state(self) -> PedalState:
        """The clutch, the AUTO request (reported once) and the last error."""
        with self._lock:
            requested, self._auto_requested = self._auto_requested, False
            return PedalState(clutch=self._clutch or self._error is not None, request_auto=requested, error=self._error)

    # --- the device ---

    def _open(self):
        try:
            import evdev
        except ImportError:
            raise DeviceError(
                f"foot pedal {self.path} needs the evdev package: pip install 'mjx-peg[hardware]'"
            ) from None
        try:
            device = evdev.InputDevice(self.path)
        except OSError as error:
            if error.errno == errno.ENOENT:
                raise DeviceError(f"foot pedal {self.path} not found") from None
            if error.errno == errno.EACCES:
                raise DeviceError(f"foot pedal {self.path}: permission denied (join the 'input' group)") from None
            raise DeviceError(f"foot pedal {self.path} could not be opened ({error.strerror})") from None
        if self.grab:
            device.grab()
        return device

    def connect(self) -> None:
        """Opens the node and starts the reader thread; raises DeviceError naming the node."""
        if self._thread is not None:
            return
        self._clutch_code = _evdev_code(self.clutch_key)
        self._auto_code = None if self.auto_key is None else _evdev_code(self.auto_key)
        self._device = self._open()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"pedal {self.path}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from evdev import ecodes

        while not self._stop.is_set():
            if self._device is None:
                try:
                    self._device = self._open()
                    with self._lock:
                        self._error, self._clutch = None, False
                    logger.info("foot pedal %s reopened", self.path)
                except DeviceError:
                    self._stop.wait(self.reconnect_interval_s)
                    continue
            try:
                ready, _, _ = select.select([self._device.fd], [], [], 0.1)
                if not ready:
                    continue
                for event in self._device.read():
                    if event.type == ecodes.EV_KEY:
                        self.handle_key_event(event.code, event.value, time.monotonic())
            except OSError as error:
                message = f"foot pedal {self.path} failed: {error.strerror or error}"
                logger.warning("%s; clutch held until it returns", message)
                with self._lock:
                    self._error = message
                self._close_device()

    def _close_device(self) -> None:
        if self._device is not None:
            with contextlib.suppress(OSError):  # gone either way
                self._device.close()
            self._device = None

    def close(self) -> None:
        """Stops the reader thread and releases the node; safe to call twice."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._close_device()

    def __enter__(self) -> EvdevPedal:
        self.connect()
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
