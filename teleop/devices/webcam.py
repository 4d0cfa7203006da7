"""The plain-webcam controller: the pose of an ArUco marker on the controller, from one camera.

For users without a depth camera. The marker's four corners give its full pose through
`cv2.solvePnP` (IPPE_SQUARE); the tool tip is a fixed offset in the marker's frame (the
marker's dictionary, id, size and tip offset: a `MarkerConfig`, from a controller file). The
frames come from a live camera or stream, or from a recorded clip played at its own rate. Depth
accuracy needs calibrated intrinsics (`CameraIntrinsics.from_json`, e.g. from OpenCV's
chessboard calibration); `CameraIntrinsics.from_fov` is a rough stand-in. An IMU and a foot
pedal can be added as for the handheld.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import cv2

from teleop.devices.base import DeviceError
from teleop.devices.frames import Frame
from teleop.devices.handheld import TrackedController
from teleop.devices.imu import SerialImu
from teleop.devices.marker import MarkerConfig
from teleop.devices.pedal import EvdevPedal
from teleop.devices.recording import VideoClip, is_video_clip
from teleop.devices.tracking import ArucoPoseTracker, CameraIntrinsics, MarkerObservation
from teleop.filters import OneEuroFilter, QuaternionOneEuroFilter


class VideoCaptureCamera:
    """A live camera through `cv2.VideoCapture` (a device index, a /dev/videoN path or a stream URL).

    Frames are stamped when they arrive. A recorded file is a `VideoClip` instead, played at
    its own frame rate.

    Args:
        camera: the index (0, 1, ...) or path.
        intrinsics: the camera's intrinsics; the camera is asked for their resolution.
        clock: the clock stamping frames.
    """

    def __init__(self, camera: int | str, intrinsics: CameraIntrinsics, clock: Callable[[], float] = time.monotonic):
        self.camera = camera
        self.intrinsics = intrinsics
        self.clock = clock
        self.name = f"camera {camera}"
        self._capture: cv2.VideoCapture | None = None

    def open(self) -> None:
        """Opens the camera at the intrinsics' resolution; DeviceError if it cannot, or delivers another size."""
        level = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)  # our message says it, once
        try:
            capture = cv2.VideoCapture(self.camera)
        finally:
            cv2.utils.logging.setLogLevel(level)
        if not capture.isOpened():
            capture.release()
            raise DeviceError(f"{self.name} could not be opened")
        capture.set(cv2.CAP_PROP_FRAME_WIDTH, self.intrinsics.width)
        capture.set(cv2.CAP_PROP_FRAME_HEIGHT, self.intrinsics.height)
        ok, image = capture.read()
        if not ok or image is None:
            capture.release()
            raise DeviceError(f"{self.name} opened but delivers no frames")
        if image.shape[:2] != (self.intrinsics.height, self.intrinsics.width):
            capture.release()
            raise DeviceError(
                f"{self.name} delivers {image.shape[1]}x{image.shape[0]} frames, the intrinsics are for "
                f"{self.intrinsics.width}x{self.intrinsics.height}"
            )
        self._capture = capture

    def read(self, timeout_s: float) -> Frame | None:
        """The next frame (VideoCapture blocks until it arrives); DeviceError if the camera stopped."""
        if self._capture is None:
            raise DeviceError(f"{self.name} is not open")
        ok, image = self._capture.read()
        if not ok or image is None:
            raise DeviceError(f"{self.name} stopped delivering frames")
        if image.ndim == 2:
            image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        return Frame(color=image, depth=None, timestamp_s=self.clock(), intrinsics=self.intrinsics)

    def close(self) -> None:
        """Releases the camera; safe to call twice."""
        if self._capture is not None:
            self._capture.release()
            self._capture = None


class WebcamController(TrackedController):
    """The controller tracked by an ArUco marker in a plain webcam's images.

    Orientation comes from the marker (filtered by a `QuaternionOneEuroFilter`) unless an IMU
    is given. See `TrackedController` for the shared arguments.

    Args:
        source: the frame source (a `VideoCaptureCamera`, or any source of colour frames).
        tracker: the `ArucoPoseTracker`.
    """

    name = "webcam"

    def __init__(self, source, tracker: ArucoPoseTracker, **kwargs):
        kwargs.setdefault("position_filter", OneEuroFilter(min_cutoff_hz=1.0, beta=0.02))
        kwargs.setdefault("orientation_filter", QuaternionOneEuroFilter(min_cutoff_hz=1.0, beta=0.3))
        super().__init__(source, **kwargs)
        self.tracker = tracker

    def _locate(self, frame: Frame) -> MarkerObservation | None:
        return self.tracker.locate(frame.color, frame.intrinsics)

    @classmethod
    def open_camera(
        cls,
        camera: int | str = 0,
        intrinsics: CameraIntrinsics | str | None = None,
        marker: MarkerConfig | None = None,
        imu_port: str | None = None,
        pedal_path: str | None = None,
        pedal_key: int | str = "KEY_B",
        horizontal_fov_deg: float = 60.0,
        loop: bool = False,
    ) -> WebcamController:
        """The webcam controller on a camera, a stream or a recorded clip (nothing opens until `connect`).

        Args:
            camera: the camera's index, /dev/videoN path or stream URL (live), or a video file
                (a recorded clip, played at its own frame rate; `teleop.devices.recording.VideoClip`).
            intrinsics: `CameraIntrinsics`, a path to their JSON, or None for a 640x480 guess
                from `horizontal_fov_deg` (positions then carry a scale error).
            marker: the ArUco marker (`MarkerConfig`, e.g. from a controller file); None: the
                default 30 mm DICT_4X4_50 marker, lowest id in view.
            imu_port: an IMU's serial port for orientation instead of the marker's.
            pedal_path: the foot pedal's /dev/input/eventN; None to use the clutch key.
            pedal_key: the key the pedal sends.
            horizontal_fov_deg: the field of view assumed without intrinsics.
            loop: a recorded clip starts over at its end instead of ending the session.
        """
        if intrinsics is None:
            intrinsics = CameraIntrinsics.from_fov(640, 480, horizontal_fov_deg)
        elif not isinstance(intrinsics, CameraIntrinsics):
            intrinsics = CameraIntrinsics.from_json(intrinsics)
        marker = marker or MarkerConfig()
        imu = SerialImu(imu_port) if imu_port else None
        pedal = EvdevPedal(pedal_path, clutch_key=pedal_key) if pedal_path else None
        source = (
            VideoClip(camera, intrinsics, loop=loop)
            if is_video_clip(camera)
            else VideoCaptureCamera(camera, intrinsics)
        )
        return cls(
            source,
            marker.pose_tracker(),
            imu=imu,
            pedal=pedal,
            orientation_source="imu" if imu else "marker",
        )
