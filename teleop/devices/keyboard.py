"""Keyboard and mouse: a device for users without the handheld, and key commands for all devices.

Both are pure state machines fed events, so `mujoco.viewer`'s `key_callback` (GLFW key codes,
key-down only), any other GUI's callbacks and the tests drive them alike. Because the viewer
reports key-down only, the clutch is a toggle and every press moves by one step.

Default keymap of `KeyboardMouseDevice` (GLFW keys; all of it configurable with `Keymap`):

    Left / Right        x - / +   (one step, `step_mm`, default 2 mm)
    Down / Up           y - / +
    Page Down / Page Up z - / +
    I / K               pitch + / -  about the controller's own x (`step_deg`, default 5 deg)
    J / L               yaw + / -    about its own y
    U / O               roll + / -   about its own z
    - / =               halve / double both steps
    Space               clutch on / off (toggle)
    G                   grip: close fully / open fully (toggle)
    Z / X               grip: open / close by a quarter
    Enter               hand control back to the policy (AUTO)

Mouse (if the GUI delivers it): a left drag moves in x/y (`mm_per_px`), a right drag turns
yaw/pitch (`deg_per_px`), the wheel moves in z (one step a notch).
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable

import numpy as np

from teleop.devices.base import ControllerSample, Device
from teleop.filters import quat_from_rotvec, quat_multiply

# GLFW's key codes (what `mujoco.viewer`'s key_callback receives) for the keys with names.
KEY_CODES = {
    "space": 32,
    "'": 39,
    ",": 44,
    "-": 45,
    ".": 46,
    "/": 47,
    ";": 59,
    "=": 61,
    "[": 91,
    "\\": 92,
    "]": 93,
    "`": 96,
    "escape": 256,
    "enter": 257,
    "tab": 258,
    "backspace": 259,
    "insert": 260,
    "delete": 261,
    "right": 262,
    "left": 263,
    "down": 264,
    "up": 265,
    "page_up": 266,
    "page_down": 267,
    "home": 268,
    "end": 269,
    **{f"f{n}": 289 + n for n in range(1, 13)},
    **{f"kp_{n}": 320 + n for n in range(10)},
    "kp_enter": 335,
}

_ACTIONS = {"release": 0, "press": 1, "repeat": 2, 0: 0, 1: 1, 2: 2}


def key_code(key: int | str) -> int:
    """A key as GLFW's code: an int passes through, "a"/"A" is 65, "space", "enter", "up"... by name."""
    if isinstance(key, int | np.integer):
        return int(key)
    if not isinstance(key, str) or not key:
        raise ValueError(f"key: expected a GLFW key code or a key name, got {key!r}")
    if len(key) == 1 and key not in KEY_CODES:
        return ord(key.upper())
    name = key.lower().replace(" ", "_")
    if name not in KEY_CODES:
        raise ValueError(f"key: unknown key name {key!r} (known: single characters and {sorted(KEY_CODES)})")
    return KEY_CODES[name]


def _action(action: int | str) -> int:
    if action not in _ACTIONS:
        raise ValueError(f"action: expected 'press', 'release', 'repeat' or GLFW's 1, 0, 2; got {action!r}")
    return _ACTIONS[action]


@dataclasses.dataclass(frozen=True)
class CommandKeys:
    """The keys of the commands every device shares (clutch, grip, AUTO)."""

    clutch: int | str = "space"
    """Toggles the clutch (or holds it, in "hold" mode, when release events arrive)."""
    grip_toggle: int | str = "g"
    """Closes the jaws fully if they are more open than half, else opens them fully."""
    grip_open: int | str = "z"
    """Opens the jaws by `grip_step`."""
    grip_close: int | str = "x"
    """Closes the jaws by `grip_step`."""
    request_auto: int | str = "enter"
    """Asks to hand control back to the policy."""


class KeyCommands:
    """The clutch, grip and AUTO request from keys: a pure state machine (thread-safe).

    Args:
        keys: the key bindings.
        clutch_mode: "toggle" (a press flips the clutch; for key-down-only callbacks) or
            "hold" (pressed while the key is down; needs release events).
        grip_step: how far one grip-open or grip-close press moves the jaws.
    """

    def __init__(self, keys: CommandKeys = CommandKeys(), clutch_mode: str = "toggle", grip_step: float = 0.25):
        if clutch_mode not in ("toggle", "hold"):
            raise ValueError(f"clutch_mode: must be 'toggle' or 'hold', got {clutch_mode!r}")
        if not 0 < grip_step <= 1:
            raise ValueError(f"grip_step: must be in (0, 1], got {grip_step}")
        self.codes = {name: key_code(getattr(keys, name)) for name in (f.name for f in dataclasses.fields(keys))}
        self.clutch_mode = clutch_mode
        self.grip_step = grip_step
        self._lock = threading.Lock()
        self._clutch = False
        self._grip = 0.0
        self._auto_requested = False

    def on_key(self, key: int | str, action: int | str = "press") -> bool:
        """Feeds one key event; returns whether the key is one of the commands."""
        code, action = key_code(key), _action(action)
        with self._lock:
            if code == self.codes["clutch"]:
                if self.clutch_mode == "hold":
                    self._clutch = action != 0
                elif action == 1:
                    self._clutch = not self._clutch
                return True
            if action != 1:  # the rest act once per press
                return code in self.codes.values()
            if code == self.codes["grip_toggle"]:
                self._grip = 0.0 if self._grip > 0.5 else 1.0
            elif code == self.codes["grip_open"]:
                self._grip = max(0.0, self._grip - self.grip_step)
            elif code == self.codes["grip_close"]:
                self._grip = min(1.0, self._grip + self.grip_step)
            elif code == self.codes["request_auto"]:
                self._auto_requested = True
            else:
                return False
            return True

    @property
    def clutch(self) -> bool:
        """Whether the clutch is on."""
        with self._lock:
            return self._clutch

    @property
    def grip(self) -> float:
        """The jaw command in [0, 1]."""
        with self._lock:
            return self._grip

    def take_request_auto(self) -> bool:
        """Whether AUTO was requested since the last call (each request is reported once)."""
        with self._lock:
            requested, self._auto_requested = self._auto_requested, False
            return requested


@dataclasses.dataclass(frozen=True)
class Keymap:
    """The motion keys of `KeyboardMouseDevice` (the command keys are in `commands`)."""

    x_minus: int | str = "left"
    x_plus: int | str = "right"
    y_minus: int | str = "down"
    y_plus: int | str = "up"
    z_minus: int | str = "page_down"
    z_plus: int | str = "page_up"
    pitch_plus: int | str = "i"
    pitch_minus: int | str = "k"
    yaw_plus: int | str = "j"
    yaw_minus: int | str = "l"
    roll_plus: int | str = "u"
    roll_minus: int | str = "o"
    step_smaller: int | str = "-"
    step_larger: int | str = "="
    commands: CommandKeys = CommandKeys()


class KeyboardMouseDevice(Device):
    """A `Device` driven by keys and the mouse: each press moves the virtual controller a step.

    Feed events with `on_key`, `on_mouse_drag` and `on_scroll` (from any thread); `latest()`
    returns the current pose, stamped with the time of the call (the state is always current).
    The pose starts at the origin, identity orientation.

    Args:
        keymap: the key bindings (see the module's docstring for the defaults).
        step_mm: translation per press.
        step_deg: rotation per press.
        mm_per_px: translation per pixel of a left drag.
        deg_per_px: rotation per pixel of a right drag.
        clutch_mode: "toggle" or "hold" (see `KeyCommands`).
        clock: the clock stamping samples.
    """

    name = "keyboard"

    def __init__(
        self,
        keymap: Keymap = Keymap(),
        step_mm: float = 2.0,
        step_deg: float = 5.0,
        mm_per_px: float = 0.2,
        deg_per_px: float = 0.3,
        clutch_mode: str = "toggle",
        clock: Callable[[], float] = time.monotonic,
    ):
        for name, value in (
            ("step_mm", step_mm),
            ("step_deg", step_deg),
            ("mm_per_px", mm_per_px),
            ("deg_per_px", deg_per_px),
        ):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be positive, got {value}")
        self.commands = KeyCommands(keymap.commands, clutch_mode=clutch_mode)
        self.step_mm = step_mm
        self.step_deg = step_deg
        self.mm_per_px = mm_per_px
        self.deg_per_px = deg_per_px
        self.clock = clock
        axis = np.eye(3)
        self._translations = {
            key_code(keymap.x_minus): -axis[0],
            key_code(keymap.x_plus): axis[0],
            key_code(keymap.y_minus): -axis[1],
            key_code(keymap.y_plus): axis[1],
            key_code(keymap.z_minus): -axis[2],
            key_code(keymap.z_plus): axis[2],
        }
        self._rotations = {
            key_code(keymap.pitch_plus): axis[0],
            key_code(keymap.pitch_minus): -axis[0],
            key_code(keymap.yaw_plus): axis[1],
            key_code(keymap.yaw_minus): -axis[1],
            key_code(keymap.roll_plus): axis[2],
            key_code(keymap.roll_minus): -axis[2],
        }
        self._step_smaller, self._step_larger = key_code(keymap.step_smaller), key_code(keymap.step_larger)
        self._lock = threading.Lock()
        self._position_mm = np.zeros(3)
        self._orientation = np.array([1.0, 0.0, 0.0, 0.0])

    def _rotate(self, rotvec_rad: np.ndarray) -> None:
        # About the controller's own axes: the increment is applied on the right.
        self._orientation = quat_multiply(self._orientation, quat_from_rotvec(rotvec_rad))
        self._orientation /= np.linalg.norm(self._orientation)

    def on_key(self, key: int | str, action: int | str = "press") -> bool:
        """Feeds one key event (GLFW code or name; "press", "release" or "repeat"); returns whether it is bound."""
        if self.commands.on_key(key, action):
            return True
        code, action = key_code(key), _action(action)
        bound = code in self._translations or code in self._rotations or code in (self._step_smaller, self._step_larger)
        if action == 0 or not bound:
            return bound
        with self._lock:
            if code in self._translations:
                self._position_mm = self._position_mm + self.step_mm * self._translations[code]
            elif code in self._rotations:
                self._rotate(np.radians(self.step_deg) * self._rotations[code])
            elif code == self._step_smaller:
                self.step_mm, self.step_deg = self.step_mm / 2, self.step_deg / 2
            else:
                self.step_mm, self.step_deg = self.step_mm * 2, self.step_deg * 2
        return True

    def on_mouse_drag(self, dx_px: float, dy_px: float, button: str = "left") -> None:
        """A drag by (dx, dy) pixels (y down, as screens): left moves in x/y, right turns yaw/pitch."""
        if button not in ("left", "right"):
            raise ValueError(f"button: must be 'left' or 'right', got {button!r}")
        with self._lock:
            if button == "left":
                self._position_mm = self._position_mm + self.mm_per_px * np.array([dx_px, -dy_px, 0.0])
            else:
                self._rotate(np.radians(self.deg_per_px) * np.array([dy_px, dx_px, 0.0]))

    def on_scroll(self, notches: float) -> None:
        """The wheel: `notches` steps in z (positive: up)."""
        with self._lock:
            self._position_mm = self._position_mm + np.array([0.0, 0.0, self.step_mm * notches])

    def latest(self) -> ControllerSample:
        """The current pose, clutch, grip and AUTO request (reported once), stamped now."""
        with self._lock:
            position, orientation = self._position_mm.copy(), self._orientation.copy()
        return ControllerSample(
            timestamp_s=self.clock(),
            position_mm=position,
            orientation_wxyz=orientation,
            clutch=self.commands.clutch,
            grip=self.commands.grip,
            request_auto=self.commands.take_request_auto(),
        )
