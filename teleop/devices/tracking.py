"""Tool-tip tracking with OpenCV: a colour marker or an ArUco marker, in depth or plain images.

The pieces are pure functions of images and intrinsics, so the tests feed them synthetic
frames with known answers:

- `CameraIntrinsics`: a pinhole camera with optional distortion, loadable from JSON;
- `deproject_pixels`: pixels and depths (mm) to 3-D points in the camera frame, with the
  distortion models of librealsense's `rs2_deproject_pixel_to_point` (none, Brown-Conrady,
  inverse Brown-Conrady), so RealSense frames need no per-pixel call into pyrealsense2;
- `ColorMarkerDetector` (HSV threshold, largest contour, its moments) and
  `ArucoMarkerDetector` (OpenCV's `cv2.aruco.ArucoDetector`), both returning a
  `MarkerDetection` in pixels;
- `DepthMarkerTracker`: a detection plus an aligned depth image to a 3-D position (a robust
  mean over the marker's pixels, or a plane fitted to them and cut by the centre's ray);
- `aruco_pose`: a marker's pose from its four corners alone (`cv2.solvePnP`, IPPE_SQUARE),
  the webcam mode's tracker.

The camera frame is OpenCV's: x right, y down, z forward along the optical axis, in mm.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from teleop.rotations import quat_from_matrix

DISTORTION_MODELS = ("none", "brown_conrady", "inverse_brown_conrady")


@dataclasses.dataclass(frozen=True)
class CameraIntrinsics:
    """A camera's pinhole intrinsics (pixels, OpenCV's convention: pixel centres at integers)."""

    width: int
    """Image width, pixels."""
    height: int
    """Image height, pixels."""
    fx: float
    """Focal length along x, pixels."""
    fy: float
    """Focal length along y, pixels."""
    cx: float
    """Principal point, x, pixels."""
    cy: float
    """Principal point, y, pixels."""
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    """Brown-Conrady coefficients (k1, k2, p1, p2, k3), OpenCV's order."""
    distortion_model: str = "brown_conrady"
    """"brown_conrady" (OpenCV's; the coefficients distort), "inverse_brown_conrady" (librealsense's
    colour streams; the coefficients undistort) or "none"."""
    depth_scale_mm: float = 1.0
    """Millimetres per unit of the depth image (1.0 for RealSense's default 1 mm units)."""

    def __post_init__(self):
        for name in ("width", "height"):
            value = getattr(self, name)
            if not (isinstance(value, int | np.integer) and value > 0):
                raise ValueError(f"{name}: must be a positive integer, got {value!r}")
        for name in ("fx", "fy", "depth_scale_mm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be positive, got {value!r}")
        for name in ("cx", "cy"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name}: must be finite, got {getattr(self, name)!r}")
        distortion = tuple(float(c) for c in self.distortion)
        if len(distortion) != 5 or not all(math.isfinite(c) for c in distortion):
            raise ValueError(
                f"distortion: expected 5 finite coefficients (k1, k2, p1, p2, k3), got {self.distortion!r}"
            )
        object.__setattr__(self, "distortion", distortion)
        if self.distortion_model not in DISTORTION_MODELS:
            raise ValueError(f"distortion_model: must be one of {DISTORTION_MODELS}, got {self.distortion_model!r}")

    @property
    def camera_matrix(self) -> np.ndarray:
        """The (3, 3) matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        """Whether any distortion is to be removed."""
        return self.distortion_model != "none" and any(c != 0.0 for c in self.distortion)

    @classmethod
    def from_fov(cls, width: int, height: int, horizontal_fov_deg: float) -> CameraIntrinsics:
        """An uncalibrated estimate: square pixels, centred principal point, no distortion."""
        if not 0 < horizontal_fov_deg < 180:
            raise ValueError(f"horizontal_fov_deg: must be in (0, 180), got {horizontal_fov_deg}")
        focal = 0.5 * width / math.tan(math.radians(0.5 * horizontal_fov_deg))
        return cls(width, height, focal, focal, (width - 1) / 2.0, (height - 1) / 2.0)

    def to_json(self, path: str | Path) -> None:
        """Writes the intrinsics as a JSON object of the fields."""
        Path(path).write_text(json.dumps(dataclasses.asdict(self), indent=2) + "\n")

    @classmethod
    def from_json(cls, path: str | Path) -> CameraIntrinsics:
        """Reads intrinsics written by `to_json` (or by hand); a bad file raises a ValueError naming it.

        Besides the fields, a `camera_matrix` (3x3 nested list) may stand for fx, fy, cx, cy.
        """
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise ValueError(f"camera intrinsics file {path} not found") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            raise ValueError(f"camera intrinsics file {path}: not readable JSON ({error})") from None
        if not isinstance(data, dict):
            raise ValueError(f"camera intrinsics file {path}: expected a JSON object")
        data = dict(data)
        if "camera_matrix" in data:
            try:
                matrix = np.asarray(data.pop("camera_matrix"), dtype=np.float64).reshape(3, 3)
            except (TypeError, ValueError):
                raise ValueError(f"camera intrinsics file {path}: camera_matrix must be 3x3") from None
            data.update(fx=matrix[0, 0], fy=matrix[1, 1], cx=matrix[0, 2], cy=matrix[1, 2])
        names = {field.name for field in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        missing = sorted({"width", "height", "fx", "fy", "cx", "cy"} - set(data))
        if unknown or missing:
            problem = f"unknown keys {unknown}" if unknown else f"missing keys {missing}"
            raise ValueError(f"camera intrinsics file {path}: {problem}")
        for name in ("fx", "fy", "cx", "cy", "depth_scale_mm"):
            if name in data and not (isinstance(data[name], int | float) and not isinstance(data[name], bool)):
                raise ValueError(f"camera intrinsics file {path}: {name}: expected a number, got {data[name]!r}")
        try:
            return cls(**data)
        except (TypeError, ValueError) as error:
            raise ValueError(f"camera intrinsics file {path}: {error}") from None


# --- Projection -----------------------------------------------------------------------------


def normalized_rays(intrinsics: CameraIntrinsics, pixels: np.ndarray) -> np.ndarray:
    """(N, 2) pixels to (N, 2) undistorted normalised coordinates (x/z, y/z)."""
    pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    if not intrinsics.has_distortion:
        return (pixels - [intrinsics.cx, intrinsics.cy]) / [intrinsics.fx, intrinsics.fy]
    if intrinsics.distortion_model == "brown_conrady":
        undistorted = cv2.undistortPoints(
            pixels.reshape(-1, 1, 2),
            intrinsics.camera_matrix,
            np.asarray(intrinsics.distortion),
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-9),
        )
        return undistorted.reshape(-1, 2).astype(np.float64)
    # librealsense's inverse Brown-Conrady: the polynomial maps distorted to undistorted directly.
    k1, k2, p1, p2, k3 = intrinsics.distortion
    x, y = ((pixels - [intrinsics.cx, intrinsics.cy]) / [intrinsics.fx, intrinsics.fy]).T
    r2 = x * x + y * y
    radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    return np.stack(
        [x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), y * radial + 2 * p2 * x * y + p1 * (r2 + 2 * y * y)],
        axis=1,
    )


def deproject_pixels(intrinsics: CameraIntrinsics, pixels: np.ndarray, depths_mm: np.ndarray) -> np.ndarray:
    """(N, 2) pixels at (N,) depths (z, mm) to (N, 3) points in the camera frame, mm."""
    rays = normalized_rays(intrinsics, pixels)
    depths_mm = np.asarray(depths_mm, dtype=np.float64).reshape(-1, 1)
    return np.concatenate([rays * depths_mm, depths_mm], axis=1)


def deproject_pixel(intrinsics: CameraIntrinsics, pixel: Sequence[float], depth_mm: float) -> np.ndarray:
    """One pixel at depth `depth_mm` (along z) to a (3,) point in the camera frame, mm."""
    return deproject_pixels(intrinsics, np.asarray(pixel)[None], np.array([depth_mm]))[0]


def project_points(intrinsics: CameraIntrinsics, points_mm: np.ndarray) -> np.ndarray:
    """(N, 3) points in the camera frame (mm) to (N, 2) pixels, with OpenCV's distortion model.

    Only for "none" and "brown_conrady" intrinsics (the inverse model has no closed-form forward map).
    """
    if intrinsics.distortion_model == "inverse_brown_conrady" and intrinsics.has_distortion:
        raise ValueError("project_points: the inverse Brown-Conrady model cannot project")
    points = np.asarray(points_mm, dtype=np.float64).reshape(-1, 1, 3)
    distortion = np.asarray(intrinsics.distortion) if intrinsics.has_distortion else np.zeros(5)
    pixels, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), intrinsics.camera_matrix, distortion)
    return pixels.reshape(-1, 2)


# --- Detection ------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class MarkerDetection:
    """A marker found in an image, in pixels."""

    center_px: np.ndarray
    """(2,) the marker's centre (x, y), sub-pixel."""
    mask: np.ndarray
    """(H, W) bool, the marker's pixels (where its depth is read)."""
    corners_px: np.ndarray | None = None
    """(4, 2) an ArUco marker's corners, clockwise from its top-left; None for a colour blob."""
    marker_id: int | None = None
    """An ArUco marker's id; None for a colour blob."""


def _as_bgr(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 BGR image, got {image.dtype} of shape {image.shape}")
    return image


class ColorMarkerDetector:
    """Finds a coloured marker (a ball or disc on the tool tip) by an HSV threshold.

    OpenCV's HSV ranges: hue 0..179, saturation and value 0..255. A hue range whose low end
    is above its high end wraps through 0 (red markers).

    Args:
        hsv_low: (h, s, v) lower bound, inclusive.
        hsv_high: (h, s, v) upper bound, inclusive.
        min_area_px: smaller blobs are noise, not the marker.
        open_radius_px: radius of the morphological opening that removes speckle (0: none).
    """

    def __init__(
        self,
        hsv_low: Sequence[int] = (40, 80, 60),
        hsv_high: Sequence[int] = (85, 255, 255),
        min_area_px: int = 30,
        open_radius_px: int = 1,
    ):
        for name, bound in (("hsv_low", hsv_low), ("hsv_high", hsv_high)):
            if len(bound) != 3 or not (0 <= bound[0] <= 179 and 0 <= bound[1] <= 255 and 0 <= bound[2] <= 255):
                raise ValueError(f"{name}: expected (h in 0..179, s in 0..255, v in 0..255), got {tuple(bound)}")
        if hsv_low[1] > hsv_high[1] or hsv_low[2] > hsv_high[2]:
            raise ValueError(f"hsv_low {tuple(hsv_low)} is above hsv_high {tuple(hsv_high)} in saturation or value")
        if min_area_px < 1:
            raise ValueError(f"min_area_px: must be at least 1, got {min_area_px}")
        if open_radius_px < 0:
            raise ValueError(f"open_radius_px: must be non-negative, got {open_radius_px}")
        self.hsv_low = tuple(int(v) for v in hsv_low)
        self.hsv_high = tuple(int(v) for v in hsv_high)
        self.min_area_px = min_area_px
        self._kernel = (
            cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * open_radius_px + 1,) * 2) if open_radius_px else None
        )

    def threshold(self, color_bgr: np.ndarray) -> np.ndarray:
        """The (H, W) uint8 mask (0 or 255) of pixels in the HSV range, speckle removed."""
        hsv = cv2.cvtColor(_as_bgr(color_bgr), cv2.COLOR_BGR2HSV)
        (h_low, s_low, v_low), (h_high, s_high, v_high) = self.hsv_low, self.hsv_high
        if h_low <= h_high:
            mask = cv2.inRange(hsv, np.array(self.hsv_low), np.array(self.hsv_high))
        else:
            mask = cv2.inRange(hsv, np.array([h_low, s_low, v_low]), np.array([179, s_high, v_high]))
            mask |= cv2.inRange(hsv, np.array([0, s_low, v_low]), np.array([h_high, s_high, v_high]))
        if self._kernel is not None:
            mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, self._kernel)
        return mask

    def detect(self, color_bgr: np.ndarray) -> MarkerDetection | None:
        """The largest blob in range, or None when there is none of `min_area_px` or more."""
        mask = self.threshold(color_bgr)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        if not contours:
            return None
        contour = max(contours, key=cv2.contourArea)
        moments = cv2.moments(contour)
        if moments["m00"] < self.min_area_px:
            return None
        blob = np.zeros_like(mask)
        cv2.drawContours(blob, [contour], -1, 255, thickness=cv2.FILLED)
        center = np.array([moments["m10"] / moments["m00"], moments["m01"] / moments["m00"]])
        return MarkerDetection(center_px=center, mask=blob > 0)


class ArucoMarkerDetector:
    """Finds an ArUco marker with OpenCV's `cv2.aruco.ArucoDetector` (sub-pixel corners).

    Args:
        dictionary: a predefined dictionary's name, e.g. "DICT_4X4_50".
        marker_id: the id to track; None tracks the lowest id in view.
        edge_refinement: refine the corners by fitting the square's edges (`refine_square_edges`);
            False keeps OpenCV's sub-pixel corners.
    """

    def __init__(self, dictionary: str = "DICT_4X4_50", marker_id: int | None = None, edge_refinement: bool = True):
        if not dictionary.startswith("DICT_") or not hasattr(cv2.aruco, dictionary):
            raise ValueError(f"dictionary: {dictionary!r} is not one of cv2.aruco's predefined dictionaries")
        self.dictionary_name = dictionary
        self.dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
        if marker_id is not None and not 0 <= marker_id < self.dictionary.bytesList.shape[0]:
            raise ValueError(f"marker_id: {marker_id} is not in {dictionary}")
        self.marker_id = marker_id
        self.edge_refinement = edge_refinement
        parameters = cv2.aruco.DetectorParameters()
        parameters.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self._detector = cv2.aruco.ArucoDetector(self.dictionary, parameters)

    def detect(self, color_bgr: np.ndarray) -> MarkerDetection | None:
        """The marker's corners, centre (where the diagonals cross) and pixels, or None if not seen."""
        gray = cv2.cvtColor(_as_bgr(color_bgr), cv2.COLOR_BGR2GRAY)
        corners, ids, _ = self._detector.detectMarkers(gray)
        if ids is None or len(ids) == 0:
            return None
        ids = ids.reshape(-1)
        candidates = np.flatnonzero(ids == self.marker_id) if self.marker_id is not None else [int(np.argmin(ids))]
        if len(candidates) == 0:
            return None
        index = int(candidates[0])
        quad = corners[index].reshape(4, 2).astype(np.float64)
        if self.edge_refinement:
            quad = refine_square_edges(gray, quad, self.dictionary.markerSize + 2)
        mask = np.zeros(gray.shape, np.uint8)
        cv2.fillConvexPoly(mask, np.round(quad * 16).astype(np.int32), 255, lineType=cv2.LINE_8, shift=4)
        return MarkerDetection(
            center_px=_diagonal_intersection(quad), mask=mask > 0, corners_px=quad, marker_id=int(ids[index])
        )


def refine_square_edges(gray: np.ndarray, quad: np.ndarray, cells: int) -> np.ndarray:
    """A square marker's corners, refined by fitting a line to each of its four edges.

    OpenCV's sub-pixel corner refinement pulls a square's corners 0.1-0.2 px inwards, which
    is a 0.3-0.5% depth error from `aruco_pose` (1-1.5 mm at 300 mm for a 30 mm marker). The
    edges of the black square against its white border carry the same information without
    that bias: along each edge, the point where the intensity crosses half way between the
    black inside and the white outside lies on the true edge under a symmetric blur, and a
    straight edge stays straight under perspective. The corners are where the fitted lines
    meet.

    Args:
        gray: the (H, W) image.
        quad: (4, 2) corners found by the detector, in order around the square.
        cells: the marker's side in cells (its bits plus the black border), which bounds
            how far across an edge the profile may look.

    Returns:
        The refined (4, 2) corners; the detector's where an edge cannot be fitted or a
        corner would move more than 1.5 px.
    """
    quad = np.asarray(quad, dtype=np.float64)
    center = quad.mean(axis=0)
    side_px = float(np.mean(np.linalg.norm(np.roll(quad, -1, axis=0) - quad, axis=1)))
    reach = min(3.0, 0.4 * side_px / cells)  # inside the black border and the white zone around it
    if reach < 1.0:
        return quad
    offsets = np.linspace(-reach, reach, 4 * int(np.ceil(reach)) + 1)
    fractions = np.linspace(0.2, 0.8, 16)
    lines = []
    for i in range(4):
        start, end = quad[i], quad[(i + 1) % 4]
        along = (end - start) / np.linalg.norm(end - start)
        normal = np.array([-along[1], along[0]])
        if normal @ (start - center) < 0:
            normal = -normal  # outwards, from black to white
        points = start + np.outer(fractions, end - start)
        samples = points[:, None, :] + offsets[None, :, None] * normal
        maps = samples.astype(np.float32)
        profile = cv2.remap(gray, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR).astype(np.float64)
        dark, light = profile[:, :2].mean(axis=1), profile[:, -2:].mean(axis=1)
        level = 0.5 * (dark + light)
        edge_points = []
        for row, (values, half, contrast) in enumerate(zip(profile, level, light - dark, strict=True)):
            if contrast < 20.0:
                continue
            above = np.flatnonzero(values >= half)
            if len(above) == 0 or above[0] == 0:
                continue
            k = above[0]
            fraction = (half - values[k - 1]) / max(values[k] - values[k - 1], 1e-9)
            edge_points.append(points[row] + (offsets[k - 1] + fraction * (offsets[k] - offsets[k - 1])) * normal)
        if len(edge_points) < 6:
            return quad
        edge_points = np.asarray(edge_points)
        mean = edge_points.mean(axis=0)
        direction = np.linalg.svd(edge_points - mean, full_matrices=False)[2][0]
        lines.append((mean, direction))
    refined = np.empty_like(quad)
    for i in range(4):
        (p0, d0), (p1, d1) = lines[i - 1], lines[i]  # the edges that meet at corner i
        matrix = np.array([d0, -d1]).T
        if abs(np.linalg.det(matrix)) < 1e-9:
            return quad
        s_, _ = np.linalg.solve(matrix, p1 - p0)
        refined[i] = p0 + s_ * d0
    if np.max(np.linalg.norm(refined - quad, axis=1)) > 1.5:
        return quad
    return refined


def _diagonal_intersection(quad: np.ndarray) -> np.ndarray:
    """Where the diagonals of a (4, 2) quadrilateral cross: a square's centre under perspective."""
    p0, p1, p2, p3 = quad
    d02, d13 = p2 - p0, p3 - p1
    denominator = d02[0] * d13[1] - d02[1] * d13[0]
    if abs(denominator) < 1e-12:
        return quad.mean(axis=0)
    offset = p1 - p0
    s = (offset[0] * d13[1] - offset[1] * d13[0]) / denominator
    return p0 + s * d02


def aruco_object_points(marker_length_mm: float) -> np.ndarray:
    """(4, 3) a square marker's corners in its own frame (x right, y up, z out of the face), mm.

    The order is OpenCV's detection order: top-left, top-right, bottom-right, bottom-left.
    """
    half = 0.5 * marker_length_mm
    return np.array([[-half, half, 0.0], [half, half, 0.0], [half, -half, 0.0], [-half, -half, 0.0]])


def aruco_pose(
    corners_px: np.ndarray, marker_length_mm: float, intrinsics: CameraIntrinsics
) -> tuple[np.ndarray, np.ndarray] | None:
    """A square marker's pose from its four corners: (R (3, 3), t (3,) mm), marker to camera.

    `cv2.solvePnP` with SOLVEPNP_IPPE_SQUARE; None if it fails or puts the marker behind the camera.
    """
    if not marker_length_mm > 0:
        raise ValueError(f"marker_length_mm: must be positive, got {marker_length_mm}")
    distortion = np.asarray(intrinsics.distortion) if intrinsics.has_distortion else np.zeros(5)
    if intrinsics.distortion_model == "inverse_brown_conrady" and intrinsics.has_distortion:
        corners_px = normalized_rays(intrinsics, corners_px) * [intrinsics.fx, intrinsics.fy] + [
            intrinsics.cx,
            intrinsics.cy,
        ]
        distortion = np.zeros(5)
    ok, rvec, tvec = cv2.solvePnP(
        aruco_object_points(marker_length_mm),
        np.asarray(corners_px, dtype=np.float64).reshape(4, 1, 2),
        intrinsics.camera_matrix,
        distortion,
        flags=cv2.SOLVEPNP_IPPE_SQUARE,
    )
    if not ok or tvec[2, 0] <= 0:
        return None
    rotation, _ = cv2.Rodrigues(rvec)
    return rotation, tvec.reshape(3)


# --- Depth ----------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class MarkerObservation:
    """A marker located in 3-D in one frame."""

    position_mm: np.ndarray
    """(3,) the tracked point in the camera frame, mm."""
    center_px: np.ndarray
    """(2,) the marker's centre in the image."""
    orientation_wxyz: np.ndarray | None = None
    """The marker's orientation in the camera frame (ArUco markers only), wxyz."""
    valid_depth_pixels: int = 0
    """How many of the marker's pixels had a usable depth."""


def _robust_inliers(values: np.ndarray, spread: float = 3.0) -> np.ndarray:
    """A mask of the values within `spread` scaled median absolute deviations of the median."""
    median = np.median(values)
    deviation = 1.4826 * np.median(np.abs(values - median))
    return np.abs(values - median) <= max(spread * deviation, 1e-6)


class DepthMarkerTracker:
    """A detector plus an aligned depth image: the marker's 3-D position in the camera frame.

    The marker's pixels (eroded, to keep clear of its edge where depth mixes with the
    background) that have a depth in range give the depth. With `depth_method="mean"` the
    depth is a robust mean (median, then the mean of the points near it) and the centre
    pixel is deprojected at it: right for a disc facing the camera. With
    `depth_method="plane"` a plane is fitted to the marker's 3-D points and cut by the
    centre's ray: right for a flat marker at any tilt (ArUco markers). With
    `depth_method="sphere"` a sphere of radius `ball_radius_mm` is fitted to the points (Gauss-
    Newton on the centre): a ball's centre, which the mean depth of its visible cap misses by
    about a fifth to a third of its radius.

    Args:
        detector: a `ColorMarkerDetector` or `ArucoMarkerDetector`.
        depth_method: "mean", "plane" or "sphere".
        depth_range_mm: depths outside (near, far) are invalid.
        min_valid_pixels: fewer valid depths than this and the marker counts as lost.
        erode_px: how far inside its outline the marker's depth is read.
        surface_offset_mm: added along the viewing ray (a ball marker's radius puts the
            point at the ball's centre instead of its visible surface).
        marker_length_mm: an ArUco marker's side; with it, observations carry the marker's
            orientation from `aruco_pose`.
        ball_radius_mm: the ball's radius, for `depth_method="sphere"`.
    """

    def __init__(
        self,
        detector: ColorMarkerDetector | ArucoMarkerDetector,
        depth_method: str = "mean",
        depth_range_mm: tuple[float, float] = (100.0, 3000.0),
        min_valid_pixels: int = 10,
        erode_px: int = 2,
        surface_offset_mm: float = 0.0,
        marker_length_mm: float | None = None,
        ball_radius_mm: float | None = None,
    ):
        if depth_method not in ("mean", "plane", "sphere"):
            raise ValueError(f"depth_method: must be 'mean', 'plane' or 'sphere', got {depth_method!r}")
        if depth_method == "sphere" and not (ball_radius_mm is not None and ball_radius_mm > 0):
            raise ValueError(f"ball_radius_mm: 'sphere' needs a positive radius, got {ball_radius_mm!r}")
        if not 0 <= depth_range_mm[0] < depth_range_mm[1]:
            raise ValueError(f"depth_range_mm: expected 0 <= near < far, got {depth_range_mm}")
        if min_valid_pixels < 3:
            raise ValueError(f"min_valid_pixels: must be at least 3, got {min_valid_pixels}")
        if marker_length_mm is not None and not marker_length_mm > 0:
            raise ValueError(f"marker_length_mm: must be positive, got {marker_length_mm}")
        self.detector = detector
        self.depth_method = depth_method
        self.depth_range_mm = depth_range_mm
        self.min_valid_pixels = min_valid_pixels
        self.surface_offset_mm = surface_offset_mm
        self.marker_length_mm = marker_length_mm
        self.ball_radius_mm = ball_radius_mm
        self._erode_kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * erode_px + 1,) * 2) if erode_px else None

    def locate(
        self, color_bgr: np.ndarray, depth: np.ndarray, intrinsics: CameraIntrinsics
    ) -> MarkerObservation | None:
        """The marker in one colour frame and its aligned (H, W) depth image; None when lost.

        `intrinsics` are the colour camera's, to which the depth image is aligned.
        """
        depth = np.asarray(depth)
        if depth.shape != np.asarray(color_bgr).shape[:2]:
            raise ValueError(f"depth image of shape {depth.shape} is not aligned to colour {color_bgr.shape[:2]}")
        detection = self.detector.detect(color_bgr)
        if detection is None:
            return None
        mask = detection.mask.astype(np.uint8)
        if self._erode_kernel is not None:
            mask = cv2.erode(mask, self._erode_kernel)
        rows, cols = np.nonzero(mask)
        depths_mm = depth[rows, cols].astype(np.float64) * intrinsics.depth_scale_mm
        near, far = self.depth_range_mm
        valid = (depths_mm > near) & (depths_mm < far)
        if np.count_nonzero(valid) < self.min_valid_pixels:
            return None
        rows, cols, depths_mm = rows[valid], cols[valid], depths_mm[valid]
        inliers = _robust_inliers(depths_mm)
        ray = np.array([*normalized_rays(intrinsics, detection.center_px[None])[0], 1.0])
        position = None
        if self.depth_method == "plane" and np.count_nonzero(inliers) >= self.min_valid_pixels:
            pixels = np.stack([cols[inliers], rows[inliers]], axis=1)
            points = deproject_pixels(intrinsics, pixels, depths_mm[inliers])
            centroid = points.mean(axis=0)
            normal = np.linalg.svd(points - centroid, full_matrices=False)[2][-1]
            along_ray = float(normal @ ray)
            if abs(along_ray) > 0.1 * np.linalg.norm(ray):  # the plane is not seen edge-on
                position = ray * float(normal @ centroid) / along_ray
        if self.depth_method == "sphere" and np.count_nonzero(inliers) >= self.min_valid_pixels:
            pixels = np.stack([cols[inliers], rows[inliers]], axis=1)
            points = deproject_pixels(intrinsics, pixels, depths_mm[inliers])
            position = _fit_sphere_center(points, self.ball_radius_mm)
        if position is None:
            position = ray * float(np.mean(depths_mm[inliers]))
        if self.surface_offset_mm:
            position = position + self.surface_offset_mm * ray / np.linalg.norm(ray)
        orientation = None
        if detection.corners_px is not None and self.marker_length_mm is not None:
            pose = aruco_pose(detection.corners_px, self.marker_length_mm, intrinsics)
            if pose is not None:
                orientation = quat_from_matrix(pose[0])
        return MarkerObservation(
            position_mm=position,
            center_px=detection.center_px,
            orientation_wxyz=orientation,
            valid_depth_pixels=int(np.count_nonzero(inliers)),
        )


def _fit_sphere_center(points: np.ndarray, radius: float, iterations: int = 10) -> np.ndarray | None:
    """The centre of the sphere of known `radius` through (N, 3) surface points (Gauss-Newton), or None."""
    mean = points.mean(axis=0)
    center = mean + radius * mean / np.linalg.norm(mean)  # behind the visible cap, along the view
    for _ in range(iterations):
        offsets = points - center
        distances = np.linalg.norm(offsets, axis=1)
        if np.any(distances < 1e-9):
            return None
        jacobian = -offsets / distances[:, None]  # d(|p - c| - r)/dc
        step = np.linalg.lstsq(jacobian, radius - distances, rcond=None)[0]
        center = center + step
        if np.linalg.norm(step) < 1e-5:
            break
    return center if np.all(np.isfinite(center)) else None


class ArucoPoseTracker:
    """The webcam mode: a marker's pose from one colour image (no depth), by `aruco_pose`.

    Args:
        detector: the `ArucoMarkerDetector`.
        marker_length_mm: the marker's black square's side.
        tip_offset_mm: (3,) the tool tip in the marker's frame (x right, y up, z out of the face).
    """

    def __init__(
        self,
        detector: ArucoMarkerDetector,
        marker_length_mm: float,
        tip_offset_mm: Sequence[float] = (0.0, 0.0, 0.0),
    ):
        if not marker_length_mm > 0:
            raise ValueError(f"marker_length_mm: must be positive, got {marker_length_mm}")
        tip = np.asarray(tip_offset_mm, dtype=np.float64)
        if tip.shape != (3,) or not np.all(np.isfinite(tip)):
            raise ValueError(f"tip_offset_mm: expected 3 finite values, got {tip_offset_mm!r}")
        self.detector = detector
        self.marker_length_mm = marker_length_mm
        self.tip_offset_mm = tip

    def locate(self, color_bgr: np.ndarray, intrinsics: CameraIntrinsics) -> MarkerObservation | None:
        """The tool tip's position and the marker's orientation in the camera frame; None when lost.

        `intrinsics` should be calibrated (`CameraIntrinsics.from_fov` is a rough guess).
        """
        detection = self.detector.detect(color_bgr)
        if detection is None:
            return None
        pose = aruco_pose(detection.corners_px, self.marker_length_mm, intrinsics)
        if pose is None:
            return None
        rotation, translation = pose
        return MarkerObservation(
            position_mm=translation + rotation @ self.tip_offset_mm,
            center_px=detection.center_px,
            orientation_wxyz=quat_from_matrix(rotation),
        )
