"""Camera-to-scene calibration: the rigid (or similarity) transform from the controller's frame.

Touch N >= 3 known points of the scene (the board's corners, say) with the controller's
tip; each gives a pair (tip in the camera frame, point in the scene), both in mm. The
transform that best maps one set onto the other, in least squares, is Kabsch's rotation
(Umeyama's, with a scale) with the translation between the centroids; its residuals say how
good the calibration is. `CameraToScene` saves and loads it as JSON.

`calibrate_main(argv)` is the command (`mjx-peg teleop calibrate ...`): from recorded point
pairs, or interactively with a device.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import datetime
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from mjx_peg.usage import ArgumentParser
from teleop.devices.base import Device, DeviceError
from teleop.rotations import quat_from_matrix, quat_multiply

FORMAT = "mjx-peg camera-to-scene"
VERSION = 1


class CalibrationError(ValueError):
    """A calibration cannot be computed, or a calibration or point file is bad (the message names it)."""


@dataclasses.dataclass(frozen=True)
class CameraToScene:
    """`p_scene = scale * rotation @ p_camera + translation_mm`, both points in mm."""

    rotation: np.ndarray
    """(3, 3) rotation from the camera (controller) frame to the scene frame."""
    translation_mm: np.ndarray
    """(3,) the camera frame's origin in the scene, mm."""
    scale: float = 1.0
    """1 for a rigid transform; fitted with `with_scale=True`."""
    rms_mm: float = 0.0
    """Root-mean-square residual over the points it was fitted to, mm."""
    max_error_mm: float = 0.0
    """Largest residual over the points it was fitted to, mm."""
    num_points: int = 0
    """How many point pairs it was fitted to."""

    def __post_init__(self):
        rotation = np.asarray(self.rotation, dtype=np.float64)
        translation = np.asarray(self.translation_mm, dtype=np.float64)
        if rotation.shape != (3, 3) or not np.all(np.isfinite(rotation)):
            raise CalibrationError(f"rotation: expected a finite 3x3 matrix, got {self.rotation!r}")
        if np.abs(rotation.T @ rotation - np.eye(3)).max() > 1e-6 or np.linalg.det(rotation) < 0:
            raise CalibrationError("rotation: not a rotation matrix (orthonormal, determinant +1)")
        if translation.shape != (3,) or not np.all(np.isfinite(translation)):
            raise CalibrationError(f"translation_mm: expected 3 finite values, got {self.translation_mm!r}")
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise CalibrationError(f"scale: must be positive, got {self.scale}")
        object.__setattr__(self, "rotation", rotation)
        object.__setattr__(self, "translation_mm", translation)

    @property
    def rotation_wxyz(self) -> np.ndarray:
        """The rotation as a wxyz unit quaternion (for orientations: `quat_multiply(q_r, q_camera)`)."""
        return quat_from_matrix(self.rotation)

    def apply(self, points_mm: np.ndarray) -> np.ndarray:
        """(..., 3) points in the camera frame to the scene, mm."""
        return self.scale * np.asarray(points_mm, dtype=np.float64) @ self.rotation.T + self.translation_mm

    def apply_orientation(self, orientation_wxyz: np.ndarray) -> np.ndarray:
        """An orientation in the camera frame to the scene frame (wxyz)."""
        return quat_multiply(self.rotation_wxyz, np.asarray(orientation_wxyz, dtype=np.float64))

    def to_dict(self) -> dict:
        """Plain JSON-able data."""
        return {
            "format": FORMAT,
            "version": VERSION,
            "rotation": self.rotation.tolist(),
            "translation_mm": self.translation_mm.tolist(),
            "scale": self.scale,
            "rms_mm": self.rms_mm,
            "max_error_mm": self.max_error_mm,
            "num_points": self.num_points,
        }

    def to_json(self, path: str | Path) -> None:
        """Writes the calibration, with the time it was made."""
        data = self.to_dict() | {"created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")}
        Path(path).write_text(json.dumps(data, indent=2) + "\n")

    @classmethod
    def from_json(cls, path: str | Path) -> CameraToScene:
        """Reads a calibration written by `to_json`; a bad file raises CalibrationError naming it."""
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise CalibrationError(f"calibration file {path} not found") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            raise CalibrationError(f"calibration file {path}: not readable JSON ({error})") from None
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise CalibrationError(f"calibration file {path}: not a camera-to-scene calibration (no format {FORMAT!r})")
        if data.get("version") != VERSION:
            raise CalibrationError(f"calibration file {path}: version {data.get('version')!r}, expected {VERSION}")
        missing = [key for key in ("rotation", "translation_mm") if key not in data]
        if missing:
            raise CalibrationError(f"calibration file {path}: missing {', '.join(missing)}")
        try:
            return cls(
                rotation=np.asarray(data["rotation"], dtype=np.float64),
                translation_mm=np.asarray(data["translation_mm"], dtype=np.float64),
                scale=float(data.get("scale", 1.0)),
                rms_mm=float(data.get("rms_mm", 0.0)),
                max_error_mm=float(data.get("max_error_mm", 0.0)),
                num_points=int(data.get("num_points", 0)),
            )
        except (TypeError, ValueError) as error:
            raise CalibrationError(f"calibration file {path}: {error}") from None


def fit_camera_to_scene(camera_mm: np.ndarray, scene_mm: np.ndarray, with_scale: bool = False) -> CameraToScene:
    """The least-squares transform from camera points to scene points (Kabsch; Umeyama with a scale).

    Args:
        camera_mm: (N, 3) the tip in the camera frame, mm.
        scene_mm: (N, 3) the same points in the scene, mm.
        with_scale: fit a scale too (a similarity transform), e.g. for an uncalibrated webcam.

    Raises:
        CalibrationError: fewer than 3 pairs, non-finite values, or points on a line.
    """
    camera = np.asarray(camera_mm, dtype=np.float64)
    scene = np.asarray(scene_mm, dtype=np.float64)
    if camera.ndim != 2 or camera.shape[1] != 3 or camera.shape != scene.shape:
        raise CalibrationError(f"expected two (N, 3) arrays of points, got shapes {camera.shape} and {scene.shape}")
    if len(camera) < 3:
        raise CalibrationError(f"at least 3 point pairs are needed, got {len(camera)}")
    if not (np.all(np.isfinite(camera)) and np.all(np.isfinite(scene))):
        raise CalibrationError("the points contain non-finite values")
    camera_mean, scene_mean = camera.mean(axis=0), scene.mean(axis=0)
    camera_centered, scene_centered = camera - camera_mean, scene - scene_mean
    for name, centered in (("camera", camera_centered), ("scene", scene_centered)):
        spread = np.linalg.svd(centered, compute_uv=False)
        if spread[1] < max(1e-6 * spread[0], 1e-3):
            raise CalibrationError(f"the {name} points lie on a line (or coincide): touch points that span a plane")
    covariance = scene_centered.T @ camera_centered / len(camera)  # (3, 3)
    u, singular_values, vt = np.linalg.svd(covariance)
    reflection = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt)) or 1.0])
    rotation = u @ reflection @ vt
    scale = 1.0
    if with_scale:
        scale = float(np.sum(singular_values * np.diag(reflection)) / np.mean(np.sum(camera_centered**2, axis=1)))
    translation = scene_mean - scale * rotation @ camera_mean
    residuals = np.linalg.norm(scale * camera @ rotation.T + translation - scene, axis=1)
    return CameraToScene(
        rotation=rotation,
        translation_mm=translation,
        scale=scale,
        rms_mm=float(np.sqrt(np.mean(residuals**2))),
        max_error_mm=float(residuals.max()),
        num_points=len(camera),
    )


# --- Point files ----------------------------------------------------------------------------


def _rows_from_csv(path: Path, columns: int) -> list[tuple[str | None, list[float]]]:
    """(name or None, values) per data row of a CSV file; a header row and `#` comments are skipped."""
    rows = []
    with path.open(newline="") as file:
        for line_number, row in enumerate(csv.reader(file), start=1):
            cells = [cell.strip() for cell in row]
            if not cells or not any(cells) or cells[0].startswith("#"):
                continue
            name = None
            if len(cells) == columns + 1:
                name, cells = cells[0], cells[1:]
            if len(cells) != columns:
                raise CalibrationError(f"{path}, line {line_number}: expected {columns} numbers, got {len(cells)}")
            try:
                values = [float(cell) for cell in cells]
            except ValueError:
                if (not rows and line_number == 1) or all(not _is_number(cell) for cell in cells):
                    continue  # a header
                raise CalibrationError(f"{path}, line {line_number}: not a number in {row}") from None
            if not all(math.isfinite(value) for value in values):
                raise CalibrationError(f"{path}, line {line_number}: non-finite number in {row}")
            rows.append((name, values))
    return rows


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise CalibrationError(f"{path}: not valid JSON ({error})") from None


def _points(value, path: Path, what: str) -> np.ndarray:
    try:
        points = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationError(f"{path}: {what} must be a list of [x, y, z] points") from None
    if points.ndim != 2 or points.shape[1] != 3:
        raise CalibrationError(f"{path}: {what} must be a list of [x, y, z] points, got shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise CalibrationError(f"{path}: {what} contains non-finite values")
    return points


def _existing(path: str | Path) -> Path:
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"{path} not found")
    return path


def load_point_pairs(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Recorded point pairs: (camera (N, 3), scene (N, 3)) in mm.

    CSV: one pair a line, `camera_x,camera_y,camera_z,scene_x,scene_y,scene_z` (an optional
    name column first, an optional header line). JSON: `{"camera_mm": [[x, y, z], ...],
    "scene_mm": [[x, y, z], ...]}` or `{"pairs": [{"camera_mm": [...], "scene_mm": [...]}, ...]}`.
    """
    path = _existing(path)
    if path.suffix.lower() == ".csv":
        rows = _rows_from_csv(path, 6)
        values = np.array([row for _, row in rows]).reshape(-1, 6)
        return values[:, :3], values[:, 3:]
    data = _read_json(path)
    if isinstance(data, dict) and "pairs" in data and isinstance(data["pairs"], list):
        try:
            camera = [pair["camera_mm"] for pair in data["pairs"]]
            scene = [pair["scene_mm"] for pair in data["pairs"]]
        except (TypeError, KeyError):
            raise CalibrationError(f"{path}: each pair needs camera_mm and scene_mm") from None
    elif isinstance(data, dict) and "camera_mm" in data and "scene_mm" in data:
        camera, scene = data["camera_mm"], data["scene_mm"]
    else:
        raise CalibrationError(f"{path}: expected camera_mm and scene_mm lists, or a list of pairs")
    camera, scene = _points(camera, path, "camera_mm"), _points(scene, path, "scene_mm")
    if len(camera) != len(scene):
        raise CalibrationError(f"{path}: {len(camera)} camera points but {len(scene)} scene points")
    return camera, scene


def save_point_pairs(path: str | Path, camera_mm: np.ndarray, scene_mm: np.ndarray, names: Sequence[str] = ()) -> None:
    """Writes point pairs as CSV (readable by `load_point_pairs`)."""
    with Path(path).open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(["name", "camera_x", "camera_y", "camera_z", "scene_x", "scene_y", "scene_z"])
        for index, (camera, scene) in enumerate(zip(camera_mm, scene_mm, strict=True)):
            name = names[index] if index < len(names) else f"point {index + 1}"
            writer.writerow([name, *(f"{v:.3f}" for v in camera), *(f"{v:.3f}" for v in scene)])


def load_scene_points(path: str | Path) -> tuple[list[str], np.ndarray]:
    """Named scene points to touch: (names, (N, 3) mm).

    CSV: `name,x,y,z` or `x,y,z` a line. JSON: `{"name": [x, y, z], ...}`, `[[x, y, z], ...]`
    or `{"points": ...}` of either.
    """
    path = _existing(path)
    if path.suffix.lower() == ".csv":
        rows = _rows_from_csv(path, 3)
        names = [name or f"point {i + 1}" for i, (name, _) in enumerate(rows)]
        return names, np.array([values for _, values in rows]).reshape(-1, 3)
    data = _read_json(path)
    if isinstance(data, dict) and "points" in data:
        data = data["points"]
    if isinstance(data, dict):
        return list(data), _points(list(data.values()), path, "points")
    points = _points(data, path, "points")
    return [f"point {i + 1}" for i in range(len(points))], points


def board_corner_points(layout: str = "paper") -> tuple[list[str], np.ndarray]:
    """The four top corners of the scene's peg board (mm, world frame), for touching."""
    from mjx_peg.dimensions import scene_dimensions

    board = scene_dimensions(layout).board
    (cx, cy), (sx, sy, sz) = board.center, board.size
    names, points = [], []
    for label_y, y in (("near", cy - sy / 2), ("far", cy + sy / 2)):
        for label_x, x in (("left", cx - sx / 2), ("right", cx + sx / 2)):
            names.append(f"board corner {label_y} {label_x} (-y/+y, -x/+x)")
            points.append((x, y, sz))
    return names, np.array(points)


# --- Interactive collection -----------------------------------------------------------------


def average_position(
    device: Device,
    samples: int = 30,
    timeout_s: float = 5.0,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> tuple[np.ndarray, float] | None:
    """The median of `samples` distinct tracked positions from `device`, and their spread (RMS, mm).

    None if fewer than `samples` arrive within `timeout_s` (the marker was not seen).
    """
    positions, last_timestamp = [], None
    deadline = clock() + timeout_s
    while len(positions) < samples and clock() < deadline:
        sample = device.latest()
        if sample is not None and sample.timestamp_s != last_timestamp:
            last_timestamp = sample.timestamp_s
            if sample.position_mm is not None:
                positions.append(sample.position_mm)
                continue
        sleep(0.005)
    if len(positions) < samples:
        return None
    positions = np.array(positions)
    median = np.median(positions, axis=0)
    return median, float(np.sqrt(np.mean(np.sum((positions - median) ** 2, axis=1))))


def collect_point_pairs(
    device: Device,
    names: Sequence[str],
    scene_mm: np.ndarray,
    samples: int = 30,
    max_spread_mm: float = 2.0,
    attempts: int = 3,
    prompt: Callable[[str], str] = input,
    echo: Callable[[str], None] = print,
) -> np.ndarray:
    """Asks the user to touch each scene point and hold still; returns the (N, 3) tip positions.

    Raises:
        CalibrationError: a point could not be measured in `attempts` tries.
    """
    camera_points = []
    for name, point in zip(names, scene_mm, strict=True):
        for attempt in range(1, attempts + 1):
            prompt(f"Touch {name} at ({point[0]:.1f}, {point[1]:.1f}, {point[2]:.1f}) mm, hold still, press Enter: ")
            measured = average_position(device, samples)
            if measured is None:
                echo(f"  the marker was not seen (attempt {attempt} of {attempts})")
                continue
            position, spread_mm = measured
            if spread_mm > max_spread_mm:
                echo(f"  the tip moved {spread_mm:.1f} mm RMS, over {max_spread_mm} (attempt {attempt} of {attempts})")
                continue
            echo(f"  tip at ({position[0]:.1f}, {position[1]:.1f}, {position[2]:.1f}) mm, spread {spread_mm:.2f} mm")
            camera_points.append(position)
            break
        else:
            raise CalibrationError(f"{name}: no steady measurement in {attempts} attempts")
    return np.array(camera_points)


# --- The command ----------------------------------------------------------------------------


def _triple(text: str) -> tuple[int, int, int]:
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected h,s,v integers, got {text!r}") from None
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"expected h,s,v integers, got {text!r}")
    return values


def _parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="mjx-peg teleop calibrate",
        description="Fit the camera-to-scene transform from touched points (recorded pairs or a live device).",
    )
    parser.add_argument("--out", required=True, type=Path, help="where to write the calibration (JSON)")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--pairs", type=Path, help="recorded point pairs (CSV or JSON; see load_point_pairs)")
    source.add_argument("--device", choices=("handheld", "webcam"), help="measure the points live with this device")
    parser.add_argument("--similarity", action="store_true", help="fit a scale too (an uncalibrated webcam)")
    parser.add_argument("--max-rms-mm", type=float, default=3.0, help="fail (exit 1) above this RMS residual")
    live = parser.add_argument_group("live measurement (--device)")
    live.add_argument("--scene-points", type=Path, help="points to touch (CSV or JSON); default: the board's corners")
    live.add_argument("--layout", default="paper", help="the scene layout whose board corners to touch")
    live.add_argument("--save-pairs", type=Path, help="also write the measured pairs (CSV)")
    live.add_argument("--samples", type=int, default=30, help="positions averaged per point")
    live.add_argument("--controller", type=Path, help="controller file naming the marker (instead of the flags)")
    live.add_argument(
        "--controller-out", type=Path, help="also write the marker the flags describe as a controller file"
    )
    live.add_argument("--marker", choices=("color", "aruco"), default="color", help="handheld: the tip's marker")
    live.add_argument("--hsv-low", type=_triple, default=(40, 80, 60), help="handheld colour marker: h,s,v low")
    live.add_argument("--hsv-high", type=_triple, default=(85, 255, 255), help="handheld colour marker: h,s,v high")
    live.add_argument("--aruco-id", type=int, default=None, help="the ArUco marker's id (default: lowest seen)")
    live.add_argument("--marker-length-mm", type=float, default=30.0, help="the ArUco marker's side, mm")
    live.add_argument(
        "--tip-offset-mm",
        type=float,
        nargs=3,
        metavar=("X", "Y", "Z"),
        default=(0.0, 0.0, 0.0),
        help="webcam: tip in marker frame",
    )
    live.add_argument("--camera", default="0", help="webcam: index or path")
    live.add_argument("--intrinsics", type=Path, help="webcam: camera intrinsics JSON (default: a 60-degree guess)")
    return parser


def _marker(args):
    """The marker the calibration tracks: the controller file's, or the one the flags describe."""
    from teleop.devices.marker import MarkerConfig

    if args.controller is not None:
        return MarkerConfig.from_json(args.controller)
    if args.device == "handheld" and args.marker == "color":
        return MarkerConfig(kind="color", hsv_low=args.hsv_low, hsv_high=args.hsv_high)
    return MarkerConfig(
        marker_id=args.aruco_id, length_mm=args.marker_length_mm, tip_offset_mm=tuple(args.tip_offset_mm)
    )


def _make_device(args, marker) -> Device:
    from teleop.devices.handheld import HandheldController
    from teleop.devices.webcam import WebcamController

    if args.device == "handheld":
        return HandheldController.open(marker)
    camera = int(args.camera) if args.camera.isdigit() else args.camera
    return WebcamController.open_camera(
        camera=camera, intrinsics=None if args.intrinsics is None else str(args.intrinsics), marker=marker
    )


def calibrate_main(
    argv: Sequence[str] | None = None,
    device: Device | None = None,
    prompt: Callable[[str], str] = input,
) -> int:
    """The calibration command: fit and save the camera-to-scene transform; returns the exit status.

    Usage (as `mjx-peg teleop calibrate ...`):

        --pairs PAIRS.csv|json --out CALIB.json [--similarity] [--max-rms-mm 3]
            fit recorded (camera, scene) point pairs (see `load_point_pairs`).
        --device handheld|webcam --out CALIB.json [--scene-points POINTS.csv|json] [--layout paper]
                 [--save-pairs PAIRS.csv] [--samples 30] [--similarity] [--max-rms-mm 3]
            touch each scene point (default: the board's four top corners) with the tip when asked;
            the median of `--samples` positions is taken per point. Handheld options: --marker
            color|aruco, --hsv-low h,s,v, --hsv-high h,s,v, --aruco-id N, --marker-length-mm L.
            Webcam options: --camera 0, --intrinsics FILE.json, --marker-length-mm L, --aruco-id N,
            --tip-offset-mm X Y Z.

    Exit status: 0 saved; 1 the device failed or the residual is above `--max-rms-mm`
    (nothing saved); 2 bad arguments or input files. Messages are one line each, on stderr.

    Args:
        argv: the arguments (without the command's name); None reads `sys.argv[1:]`.
        device: with `--device`, use this device instead of opening one (tests, other front-ends).
        prompt: asks the user to touch a point (`input` by default).
    """
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # --help
        return int(exit_.code or 0)
    try:
        if args.pairs is not None:
            camera_mm, scene_mm = load_point_pairs(args.pairs)
            names: list[str] = []
        else:
            if args.samples < 1:
                raise CalibrationError(f"--samples: must be at least 1, got {args.samples}")
            if args.scene_points is not None:
                names, scene_mm = load_scene_points(args.scene_points)
            else:
                names, scene_mm = board_corner_points(args.layout)
            if len(scene_mm) < 3:
                raise CalibrationError(f"at least 3 scene points are needed, got {len(scene_mm)}")
            marker = _marker(args)
            own_device = device is None
            device = device or _make_device(args, marker)
            try:
                if own_device:
                    device.connect()
                camera_mm = collect_point_pairs(device, names, scene_mm, samples=args.samples, prompt=prompt)
            finally:
                if own_device:
                    device.close()
            if args.save_pairs is not None:
                save_point_pairs(args.save_pairs, camera_mm, scene_mm, names)
        calibration = fit_camera_to_scene(camera_mm, scene_mm, with_scale=args.similarity)
    except (CalibrationError, ValueError) as error:
        print(f"calibrate: {error}", file=sys.stderr)
        return 2
    except (DeviceError, KeyboardInterrupt, EOFError) as error:
        print(f"calibrate: {error or type(error).__name__}", file=sys.stderr)
        return 1
    summary = (
        f"RMS residual {calibration.rms_mm:.2f} mm (max {calibration.max_error_mm:.2f} mm) over "
        f"{calibration.num_points} points" + (f", scale {calibration.scale:.4f}" if args.similarity else "")
    )
    if calibration.rms_mm > args.max_rms_mm:
        print(f"calibrate: {summary}: above --max-rms-mm {args.max_rms_mm}; not saved", file=sys.stderr)
        return 1
    calibration.to_json(args.out)
    print(f"{summary}; saved to {args.out}")
    if args.controller_out is not None and args.device is not None:
        marker.to_json(args.controller_out)
        print(f"controller file: {args.controller_out} ({marker.describe()})")
    return 0
