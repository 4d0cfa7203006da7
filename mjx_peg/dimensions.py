"""Every dimension of the peg-transfer scene, in millimetres and degrees.

This module is the one place where the scene's sizes live. `mjx_peg.scene` turns them into
MJCF (metres and radians, as MuJoCo expects) and `mjx_peg.task` reads the same numbers for
the grasp geometry, so the physics, the renderer and the reward always agree.

World frame: the table top is the plane z = 0, +x points from the board towards region A,
+z points up.
"""

from __future__ import annotations

import dataclasses
import math

MM = 1e-3
"""Metres per millimetre: the dimensions (mm) times MM are MJCF's metres."""

Point2 = tuple[float, float]
Rect = tuple[float, float, float, float]  # (x_min, y_min, x_max, y_max)


@dataclasses.dataclass(frozen=True)
class BoardDimensions:
    """The peg board and its pegs."""

    size: tuple[float, float, float] = (76.0, 60.0, 5.0)
    """Full extent (x, y, z) of the board; it rests on the table."""
    center: Point2 = (0.0, 0.0)
    """Centre of the board on the table."""
    peg_radius: float = 2.0
    """Radius of every peg."""
    peg_height: float = 25.0
    """Height of a peg above the board's top."""


@dataclasses.dataclass(frozen=True)
class RingDimensions:
    """The transfer object: a regular polygonal ring, like the FLS triangle."""

    num_sides: int = 3
    """Number of sides of the polygon (3: the FLS triangle)."""
    apothem: float = 7.0
    """Distance from the ring's centre to the centreline of each wall."""
    wall_thickness: float = 2.0
    """Thickness of a wall, across its outward normal."""
    wall_height: float = 6.0
    """Height of the walls."""
    mass_g: float = 2.0
    """Mass of the ring in grams."""

    @property
    def side_length(self) -> float:
        """Length of one wall along its centreline."""
        return 2.0 * self.apothem * math.tan(math.pi / self.num_sides)

    @property
    def hole_inradius(self) -> float:
        """Radius of the largest circle that fits in the hole (must exceed a peg's radius)."""
        return self.apothem - 0.5 * self.wall_thickness


@dataclasses.dataclass(frozen=True)
class InstrumentDimensions:
    """A da Vinci-like instrument tip: shaft, roll, a wrist (pitch, yaw) and two jaws."""

    shaft_radius: float = 2.5
    shaft_length: float = 60.0
    clevis_size: tuple[float, float, float] = (13.0, 3.5, 4.0)
    """Full extent of the clevis that carries the jaws; its long side is the opening axis."""
    jaw_length: float = 10.0
    jaw_thickness: float = 1.2
    jaw_width: float = 2.5
    jaw_gap: float = 3.0
    """Gap between the jaws' inner faces at their hinges when the jaws are closed parallel."""
    jaw_open_deg: float = 14.0
    """Opening of each jaw (about its hinge) during coarse control."""
    jaw_range_deg: tuple[float, float] = (-12.0, 35.0)
    """Joint range of each jaw: negative closes past parallel, which lets the jaws squeeze."""
    roll_range_deg: tuple[float, float] = (-270.0, 270.0)
    """Joint range of the roll. The jaws look the same every 180 degrees, so a frame cannot tell
    a roll near a narrow limit from the one 180 degrees away, which can still turn: with
    +-120, a third of a CPU-trained policy's failed episodes pushed against the limit, frame
    after frame. Starting within +-90, the nearest grasp angle is never more than 90 degrees
    away, and a limit 180 degrees beyond that is out of a policy's way."""
    wrist_range_deg: tuple[float, float] = (-60.0, 60.0)
    mass_g: float = 60.0


@dataclasses.dataclass(frozen=True)
class CameraDimensions:
    """The endoscope: a fixed pinhole camera looking down at the board."""

    position: tuple[float, float, float] = (11.0, -40.0, 200.0)
    look_at: tuple[float, float, float] = (11.0, 0.0, 0.0)
    fovy_deg: float = 45.0


@dataclasses.dataclass(frozen=True)
class TaskLayout:
    """Where things are: pegs, the paper's positions 1-3, region A, the workspace."""

    pegs: tuple[Point2, ...] = ((-18.0, 12.0), (18.0, 12.0), (0.0, -16.0))
    """Centres of all pegs on the board."""
    positions: tuple[int, ...] = (0, 1, 2)
    """Indices into `pegs` of the paper's positions 1, 2 and 3."""
    region_a: Rect = (44.0, -14.0, 54.0, 14.0)
    """Rectangle beside the board where the instrument starts and is reset to."""
    workspace: Rect = (-34.0, -30.0, 58.0, 30.0)
    """Rectangle the tool tip may move in; commands beyond it are clamped."""
    tip_height: float = 40.0
    """Fixed height of the tool tip above the table during coarse control."""


def fls_layout() -> TaskLayout:
    """The full FLS board: two groups of six pegs, positions 1-3 among them."""
    pegs: list[Point2] = []
    for group_x in (-28.0, 28.0):
        for k in range(6):
            angle = math.radians(90.0 + 60.0 * k)
            pegs.append((group_x + 20.0 * math.cos(angle), 20.0 * math.sin(angle)))
    # Positions 1, 2, 3: the top peg of the left group, the top peg of the right group,
    # the bottom peg of the right group.
    return TaskLayout(
        pegs=tuple(pegs),
        positions=(0, 6, 9),
        region_a=(62.0, -20.0, 76.0, 20.0),
        workspace=(-52.0, -40.0, 80.0, 40.0),
    )


LAYOUTS = {"paper": TaskLayout, "fls": fls_layout}
"""Named layouts: a function that returns the `TaskLayout`."""

BOARDS = {"paper": BoardDimensions, "fls": lambda: BoardDimensions(size=(112.0, 80.0, 5.0))}
"""The board that goes with each named layout."""


@dataclasses.dataclass(frozen=True)
class SceneDimensions:
    """All dimensions of one scene."""

    board: BoardDimensions = BoardDimensions()
    ring: RingDimensions = RingDimensions()
    instrument: InstrumentDimensions = InstrumentDimensions()
    camera: CameraDimensions = CameraDimensions()
    layout: TaskLayout = TaskLayout()
    table_size: tuple[float, float, float] = (400.0, 320.0, 4.0)


def scene_dimensions(layout: str = "paper") -> SceneDimensions:
    """The default dimensions for a named layout ("paper" or "fls")."""
    if layout not in LAYOUTS:
        raise ValueError(f"layout: unknown layout {layout!r}; choose one of {sorted(LAYOUTS)}")
    return SceneDimensions(board=BOARDS[layout](), layout=LAYOUTS[layout]())
