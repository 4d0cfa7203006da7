"""Synthesized camera input with known ground truth: a hand-held marker filmed by a pinhole camera.

`HandMotion` is the truth: the tracked point's position (camera frame, mm) and the marker's
orientation over time. `aruco_frame` projects an ArUco marker at a pose into a colour image
(the homography of its corners under the intrinsics), `ball_frames` ray-casts a coloured ball
into colour and aligned depth images. Noise is added as a camera's would be. The helpers write
clips (`write_clip`), RGB-D recordings and serve a paced MJPEG stream (`MjpegServer`).
"""

from __future__ import annotations

import dataclasses
import http.server
import socketserver
import threading
import time

import cv2
import numpy as np

from teleop.devices.tracking import CameraIntrinsics
from teleop.rotations import quat_from_matrix

FPS = 30.0
INTRINSICS = CameraIntrinsics(640, 480, 600.0, 600.0, 319.5, 239.5, distortion_model="none")


def _rotation(axis: str, degrees: float) -> np.ndarray:
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@dataclasses.dataclass(frozen=True)
class HandMotion:
    """Hold, 40 mm along -x, hold, 30 mm along y, hold, an occlusion, hold, a 30-degree roll, hold.

    At 20 mm/s and 30 deg/s, 300 mm in front of the camera, the marker tilted so its pose is
    unambiguous. Times in s; positions in the camera frame (x right, y down, z forward), mm.
    """

    start_mm: tuple[float, float, float] = (20.0, -10.0, 300.0)
    speed_mm_s: float = 20.0
    roll_speed_deg_s: float = 30.0
    hold_s: float = 1.0
    occlusion_s: float = 1.0

    @property
    def segments(self) -> list[tuple[str, float]]:
        """(kind, duration) in order: "hold", "x", "y", "occluded", "roll"."""
        return [
            ("hold", self.hold_s),
            ("x", 40.0 / self.speed_mm_s),
            ("hold", 0.5),
            ("y", 30.0 / self.speed_mm_s),
            ("hold", self.hold_s),
            ("occluded", self.occlusion_s),
            ("hold", self.hold_s),
            ("roll", 30.0 / self.roll_speed_deg_s),
            ("hold", self.hold_s),
        ]

    @property
    def duration_s(self) -> float:
        """The motion's length."""
        return sum(d for _, d in self.segments)

    @property
    def travel_mm(self) -> float:
        """The true path length of the tracked point."""
        return 70.0

    def occluded(self, t: float) -> bool:
        """Whether the marker is hidden at time t."""
        start = 0.0
        for kind, duration in self.segments:
            if kind == "occluded" and start <= t < start + duration:
                return True
            start += duration
        return False

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(position (3,) mm, rotation (3, 3) marker to camera) at time t."""
        position = np.array(self.start_mm, float)
        roll = 0.0
        start = 0.0
        for kind, duration in self.segments:
            fraction = float(np.clip((t - start) / duration, 0.0, 1.0))
            if kind == "x":
                position[0] -= 40.0 * fraction
            elif kind == "y":
                position[1] += 30.0 * fraction
            elif kind == "roll":
                roll += 30.0 * fraction
            start += duration
        # Facing the camera (its z out of the face towards the lens, its y up), tilted 25 degrees
        # about x and 10 about y; the roll turns it about its own normal.
        facing = _rotation("x", 180.0)
        rotation = _rotation("x", 25.0) @ _rotation("y", 10.0) @ facing @ _rotation("z", roll)
        return position, rotation

    def truth(self, step_s: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
        """Densely sampled (positions (N, 3), quaternions (N, 4) wxyz) over the whole motion."""
        times = np.arange(0.0, self.duration_s + step_s, step_s)
        poses = [self.pose(t) for t in times]
        return np.array([p for p, _ in poses]), np.array([quat_from_matrix(r) for _, r in poses])


def aruco_frame(
    position_mm: np.ndarray,
    rotation: np.ndarray,
    rng: np.random.Generator,
    length_mm: float = 30.0,
    dictionary: str = "DICT_4X4_50",
    marker_id: int = 0,
    occluded: bool = False,
    noise: float = 2.0,
    intrinsics: CameraIntrinsics = INTRINSICS,
) -> np.ndarray:
    """A (H, W, 3) BGR frame of the ArUco marker (with its white border) at the pose, over a grey scene."""
    aruco = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    cells = aruco.markerSize + 2
    cell_px = 24
    border_cells = 1  # the white quiet zone around the black square, in cells
    marker = cv2.aruco.generateImageMarker(aruco, marker_id, cells * cell_px, borderBits=1)
    image = cv2.copyMakeBorder(marker, *(4 * [border_cells * cell_px]), cv2.BORDER_CONSTANT, value=255)
    side_px = image.shape[0]
    half_mm = 0.5 * length_mm * side_px / (cells * cell_px)
    corners_mm = half_mm * np.array([[-1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [1.0, -1.0, 0.0], [-1.0, -1.0, 0.0]])
    points = (rotation @ corners_mm.T).T + position_mm
    pixels = (intrinsics.camera_matrix @ points.T).T
    pixels = (pixels[:, :2] / pixels[:, 2:]).astype(np.float32)
    source = np.array([[-0.5, -0.5], [side_px - 0.5, -0.5], [side_px - 0.5, side_px - 0.5], [-0.5, side_px - 0.5]])
    # Rendered at 4x and averaged down (a camera's pixels integrate the light over their area).
    ss = 4
    scaled = (pixels + 0.5) * ss - 0.5
    homography = cv2.getPerspectiveTransform(source.astype(np.float32), scaled.astype(np.float32))
    size = (intrinsics.width * ss, intrinsics.height * ss)
    warped = cv2.warpPerspective(image, homography, size, flags=cv2.INTER_LINEAR, borderValue=0)
    coverage = cv2.warpPerspective(np.full_like(image, 255), homography, size, flags=cv2.INTER_LINEAR, borderValue=0)
    alpha = coverage.astype(np.float32) / 255.0
    fine = 110.0 * (1.0 - alpha) + warped.astype(np.float32) * alpha
    gray = cv2.resize(fine, (intrinsics.width, intrinsics.height), interpolation=cv2.INTER_AREA)
    if occluded:  # a hand-sized grey card in front of the marker
        center = pixels.mean(axis=0).astype(int)
        cv2.rectangle(gray, tuple(center - 90), tuple(center + 90), 90.0, thickness=-1)
    gray = gray + rng.normal(0.0, noise, gray.shape)
    return cv2.cvtColor(np.clip(gray, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)


def ball_frames(
    center_mm: np.ndarray,
    radius_mm: float,
    rng: np.random.Generator,
    occluded: bool = False,
    depth_noise_mm: float = 1.0,
    background_mm: float = 700.0,
    intrinsics: CameraIntrinsics = INTRINSICS,
) -> tuple[np.ndarray, np.ndarray]:
    """(BGR (H, W, 3), depth (H, W) uint16 mm) of a green ball over a grey wall, ray-cast per pixel."""
    u, v = np.meshgrid(np.arange(intrinsics.width), np.arange(intrinsics.height))
    rays = np.stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, np.ones(u.shape)], -1)
    # z of the nearest hit of the ray (x, y, 1) z with the sphere |p - c| = r.
    a = np.sum(rays * rays, -1)
    b = -2.0 * rays @ center_mm
    c = center_mm @ center_mm - radius_mm**2
    discriminant = b * b - 4 * a * c
    hit = discriminant > 0
    z = np.where(hit, (-b - np.sqrt(np.maximum(discriminant, 0.0))) / (2 * a), background_mm)
    color = np.empty((*u.shape, 3), np.float32)
    color[:] = (120.0, 120.0, 120.0)
    color[hit] = (40.0, 190.0, 60.0)  # BGR green
    if occluded:
        x0, y0 = (intrinsics.camera_matrix @ center_mm)[:2] / center_mm[2]
        box = (np.abs(u - x0) < 80) & (np.abs(v - y0) < 80)
        color[box] = (90.0, 90.0, 90.0)
        z = np.where(box, center_mm[2] - 60.0, z)
    color += rng.normal(0.0, 2.0, color.shape)
    depth = np.round(z + rng.normal(0.0, depth_noise_mm, z.shape))
    return np.clip(color, 0, 255).astype(np.uint8), depth.astype(np.uint16)


def write_clip(path, frames, fps: float = FPS) -> None:
    """Writes BGR frames to a video file (mp4v in .mp4, MJPG in .avi)."""
    codec = "MJPG" if str(path).endswith(".avi") else "mp4v"
    first = frames[0]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*codec), fps, (first.shape[1], first.shape[0]))
    assert writer.isOpened(), f"OpenCV cannot write {path}"
    for frame in frames:
        writer.write(frame)
    writer.release()


class MjpegServer:
    """Serves frames as a live MJPEG stream over HTTP on localhost, paced at `fps`; the last frame repeats.

    Use as a context manager; `url` is the stream's address.
    """

    def __init__(self, frames, fps: float = FPS, linger_s: float = 30.0):
        jpegs = [cv2.imencode(".jpg", f, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes() for f in frames]
        period = 1.0 / fps

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):
                self.send_response(200)
                self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
                self.end_headers()
                start = time.monotonic()
                count = len(jpegs) + int(linger_s * fps)
                for index in range(count):
                    delay = start + index * period - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    data = jpegs[min(index, len(jpegs) - 1)]
                    header = b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: %d\r\n\r\n" % len(data)
                    try:
                        self.wfile.write(header + data + b"\r\n")
                    except (BrokenPipeError, ConnectionResetError):
                        return

            def log_message(self, *args):
                pass

        self._server = socketserver.ThreadingTCPServer(("127.0.0.1", 0), Handler)
        self._server.daemon_threads = True
        self.url = f"http://127.0.0.1:{self._server.server_address[1]}/stream.mjpg"

    def __enter__(self) -> MjpegServer:
        threading.Thread(target=self._server.serve_forever, daemon=True).start()
        return self

    def __exit__(self, *exc_info) -> None:
        self._server.shutdown()
        self._server.server_close()
