"""The controller's marker as configuration: a controller file, its printable marker, its trackers.

A controller file (JSON) says what the camera looks for on the handheld controller:

    {"format": "mjx-peg controller", "version": 1,
     "marker": {"kind": "aruco", "dictionary": "DICT_4X4_50", "id": 0, "length_mm": 30.0,
                "tip_offset_mm": [0.0, 0.0, 0.0]}}

or, for a coloured ball on the tip (depth camera only), `"kind": "color"` with `hsv_low`,
`hsv_high` and `ball_radius_mm`. `mjx-peg teleop marker` writes one with the marker to print
(an SVG at its true size); `mjx-peg teleop --controller FILE` and `teleop calibrate
--controller FILE` read it, and the session prints `MarkerConfig.describe()` at its start.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import cv2

from mjx_peg.usage import ArgumentParser
from teleop.devices.tracking import ArucoMarkerDetector, ArucoPoseTracker, ColorMarkerDetector, DepthMarkerTracker

FORMAT = "mjx-peg controller"
VERSION = 1
KINDS = ("aruco", "color")


@dataclasses.dataclass(frozen=True)
class MarkerConfig:
    """The marker on the controller and where the tool tip is relative to it."""

    kind: str = "aruco"
    """"aruco" (a square ArUco marker: position and orientation) or "color" (a coloured ball or
    disc: position only, with a depth camera)."""
    dictionary: str = "DICT_4X4_50"
    """The ArUco dictionary (OpenCV's predefined names)."""
    marker_id: int | None = None
    """The ArUco marker's id; None tracks the lowest id in view (the printed one is id 0)."""
    length_mm: float = 30.0
    """The ArUco marker's black square's side, mm: every tracked distance scales with it."""
    tip_offset_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """The tool tip in the marker's frame (x right, y up, z out of its face), mm."""
    hsv_low: tuple[int, int, int] = (40, 80, 60)
    """The colour marker's HSV lower bound (OpenCV's ranges)."""
    hsv_high: tuple[int, int, int] = (85, 255, 255)
    """The colour marker's HSV upper bound."""
    ball_radius_mm: float = 0.0
    """A ball marker's radius: the tracked point is the centre of the sphere fitted to its
    visible surface; 0 for a flat disc facing the camera (the mean depth of its pixels)."""

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"kind: must be one of {KINDS}, got {self.kind!r}")
        if not isinstance(self.length_mm, int | float) or not (math.isfinite(self.length_mm) and self.length_mm > 0):
            raise ValueError(f"length_mm: must be a positive number, got {self.length_mm!r}")
        tip = tuple(self.tip_offset_mm)
        if len(tip) != 3 or not all(isinstance(v, int | float) and math.isfinite(v) for v in tip):
            raise ValueError(f"tip_offset_mm: expected 3 finite numbers, got {self.tip_offset_mm!r}")
        object.__setattr__(self, "tip_offset_mm", tuple(float(v) for v in tip))
        if self.marker_id is not None and not (isinstance(self.marker_id, int) and self.marker_id >= 0):
            raise ValueError(f"id: must be a non-negative whole number or null, got {self.marker_id!r}")
        if not (math.isfinite(self.ball_radius_mm) and self.ball_radius_mm >= 0):
            raise ValueError(f"ball_radius_mm: must be non-negative, got {self.ball_radius_mm!r}")
        if self.kind == "aruco":
            ArucoMarkerDetector(self.dictionary, self.marker_id)  # raises naming a bad dictionary or id
        else:
            ColorMarkerDetector(self.hsv_low, self.hsv_high)  # raises naming bad bounds
        object.__setattr__(self, "hsv_low", tuple(int(v) for v in self.hsv_low))
        object.__setattr__(self, "hsv_high", tuple(int(v) for v in self.hsv_high))

    def describe(self) -> str:
        """One line for the session's start: what the camera tracks."""
        if self.kind == "color":
            ball = f", ball radius {self.ball_radius_mm:g} mm" if self.ball_radius_mm else ""
            return f"colour marker, HSV {self.hsv_low} to {self.hsv_high}{ball} (position only)"
        which = "the lowest id in view" if self.marker_id is None else f"id {self.marker_id}"
        tip = ", ".join(f"{v:g}" for v in self.tip_offset_mm)
        return f"ArUco {self.dictionary} {which}, side {self.length_mm:g} mm, tip offset ({tip}) mm"

    # --- trackers ---

    def detector(self) -> ArucoMarkerDetector | ColorMarkerDetector:
        """The marker's detector in colour images."""
        if self.kind == "aruco":
            return ArucoMarkerDetector(self.dictionary, self.marker_id)
        return ColorMarkerDetector(self.hsv_low, self.hsv_high)

    def pose_tracker(self) -> ArucoPoseTracker:
        """The webcam's tracker: the pose from the marker's corners alone (ArUco markers only)."""
        if self.kind != "aruco":
            raise ValueError("a plain webcam tracks an ArUco marker; a colour marker needs the depth camera")
        return ArucoPoseTracker(self.detector(), self.length_mm, self.tip_offset_mm)

    def depth_tracker(self) -> DepthMarkerTracker:
        """The depth camera's tracker: a colour blob's mean depth, or an ArUco marker's fitted plane."""
        if self.kind == "color" and self.ball_radius_mm > 0:
            return DepthMarkerTracker(self.detector(), depth_method="sphere", ball_radius_mm=self.ball_radius_mm)
        if self.kind == "color":
            return DepthMarkerTracker(self.detector())
        return DepthMarkerTracker(self.detector(), depth_method="plane", marker_length_mm=self.length_mm)

    # --- files ---

    def to_dict(self) -> dict:
        """The controller file's contents."""
        if self.kind == "aruco":
            marker = {
                "kind": "aruco",
                "dictionary": self.dictionary,
                "id": self.marker_id,
                "length_mm": self.length_mm,
                "tip_offset_mm": list(self.tip_offset_mm),
            }
        else:
            marker = {
                "kind": "color",
                "hsv_low": list(self.hsv_low),
                "hsv_high": list(self.hsv_high),
                "ball_radius_mm": self.ball_radius_mm,
            }
        return {"format": FORMAT, "version": VERSION, "marker": marker}

    def to_json(self, path: str | Path) -> None:
        """Writes the controller file."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def from_json(cls, path: str | Path) -> MarkerConfig:
        """Reads a controller file; a ValueError names the file and what is wrong with it."""
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise ValueError(f"controller file {path} not found") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            raise ValueError(f"controller file {path}: not readable JSON ({error})") from None
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ValueError(f"controller file {path}: not an {FORMAT!r} file (its 'format' key)")
        if data.get("version") != VERSION:
            raise ValueError(f"controller file {path}: version {data.get('version')!r}, this program reads {VERSION}")
        marker = data.get("marker")
        if not isinstance(marker, dict):
            raise ValueError(f"controller file {path}: 'marker' must be an object")
        known = {"kind", "dictionary", "id", "length_mm", "tip_offset_mm", "hsv_low", "hsv_high", "ball_radius_mm"}
        unknown = sorted(set(marker) - known)
        if unknown:
            raise ValueError(f"controller file {path}: unknown marker keys {unknown}")
        fields = {("marker_id" if key == "id" else key): value for key, value in marker.items()}
        for key in ("tip_offset_mm", "hsv_low", "hsv_high"):
            if key in fields and not isinstance(fields[key], list):
                raise ValueError(f"controller file {path}: marker {key} must be a list")
        try:
            return cls(**fields)
        except (TypeError, ValueError) as error:
            raise ValueError(f"controller file {path}: marker {error}") from None

    # --- printing ---

    def svg(self, margin_mm: float = 10.0) -> str:
        """The ArUco marker as an SVG at its true size (print it at 100%), with a white border and a caption."""
        if self.kind != "aruco":
            raise ValueError("only an ArUco marker can be printed")
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        cells = dictionary.markerSize + 2  # the bits and the black border around them
        bits = cv2.aruco.generateImageMarker(dictionary, self.marker_id or 0, cells, borderBits=1) < 128
        cell_mm = self.length_mm / cells
        width, height = self.length_mm + 2 * margin_mm, self.length_mm + 2 * margin_mm + 8.0
        rects = [
            f'<rect x="{margin_mm + c * cell_mm:.4f}" y="{margin_mm + r * cell_mm:.4f}" '
            f'width="{cell_mm:.4f}" height="{cell_mm:.4f}"/>'
            for r in range(cells)
            for c in range(cells)
            if bits[r, c]
        ]
        caption = (
            f"{self.dictionary} id {self.marker_id or 0}: print at 100%; the black square is {self.length_mm:g} mm"
        )
        return "\n".join(
            [
                f'<svg xmlns="http://www.w3.org/2000/svg" width="{width:g}mm" height="{height:g}mm" '
                f'viewBox="0 0 {width:g} {height:g}">',
                f'<rect width="{width:g}" height="{height:g}" fill="white"/>',
                '<g fill="black" shape-rendering="crispEdges">',
                *rects,
                "</g>",
                f'<text x="{width / 2:g}" y="{height - 4:g}" font-family="sans-serif" font-size="2.6" '
                f'text-anchor="middle">{caption}</text>',
                "</svg>",
                "",
            ]
        )


def _parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="mjx-peg teleop marker",
        description="Write the ArUco marker to print (SVG, true size) and the controller file that describes it.",
    )
    parser.add_argument("--out", type=Path, required=True, help="the marker to print (.svg)")
    parser.add_argument("--controller-out", type=Path, help="also write the controller file (JSON)")
    parser.add_argument("--dictionary", default="DICT_4X4_50", help="the ArUco dictionary")
    parser.add_argument("--id", type=int, default=0, help="the marker's id")
    parser.add_argument("--length-mm", type=float, default=30.0, help="the black square's side, mm")
    parser.add_argument(
        "--tip-offset-mm",
        type=float,
        nargs=3,
        default=(0.0, 0.0, 0.0),
        metavar=("X", "Y", "Z"),
        help="the tip in the marker's frame, mm",
    )
    return parser


def marker_main(argv: Sequence[str]) -> int:
    """`mjx-peg teleop marker`: writes the printable marker and the controller file; the exit status."""
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exit_:
        return int(exit_.code or 0)
    if args.out.suffix.lower() != ".svg":
        print(f"mjx-peg teleop marker: --out {args.out}: must end in .svg", file=sys.stderr)
        return 2
    try:
        marker = MarkerConfig("aruco", args.dictionary, args.id, args.length_mm, tuple(args.tip_offset_mm))
        args.out.write_text(marker.svg())
        if args.controller_out is not None:
            marker.to_json(args.controller_out)
    except (ValueError, OSError) as error:
        print(f"mjx-peg teleop marker: {error}", file=sys.stderr)
        return 2
    print(f"marker: {marker.describe()}; print {args.out} at 100%")
    if args.controller_out is not None:
        print(f"controller file: {args.controller_out} (pass it as --controller)")
    return 0
