"""The simulated participant's hand as the handheld controller reports it: a depth camera and an IMU.

`TrackedHand` is a `Device` that holds a simulated participant's true hand (its pose with
tremor, sampled every tick) and reports what the paper's apparatus would: the tool tip as a
depth camera tracks it, then the handheld's own position filter; the orientation as an IMU
measures it, then the same `ahrs` fusion the handheld uses. M and Fig. 2(b) are then computed
from the reported signal, as for a person.

- **Depth camera** (`camera_hz`): each frame sees the true tip `latency_s` before it arrives,
  with white noise of `position_noise_mm` per axis, and loses the marker with probability
  `dropout_rate` (no position: the runtime holds, the filter restarts).
- **Position filter**: `teleop.devices.handheld.POSITION_FILTER`, the One Euro filter of the
  handheld controller, run on the frame's capture times.
- **IMU** (`imu_hz`): the gyro reads the hand's body-frame angular velocity plus a constant
  bias (drawn per axis with SD `gyro_bias_deg_s`) and white noise; the accelerometer reads
  gravity in the body frame plus white noise (the hand's own acceleration, below 0.2 m/s^2 at
  these speeds, is left out). `teleop.devices.imu.OrientationEstimator` (Madgwick) fuses them.

`APPARATUS_PARAMETERS` gives each value's source; the ones without a measurement behind them
are swept (`teleop.study.sweep`).
"""

from __future__ import annotations

import bisect
import dataclasses
import math

import numpy as np

from mjx_peg.config import check_field_types
from teleop.devices.base import ControllerSample, Device
from teleop.devices.handheld import POSITION_FILTER
from teleop.devices.imu import OrientationEstimator, RawImuRecord
from teleop.filters import OneEuroFilter
from teleop.rotations import (
    quat_conjugate,
    quat_from_rotvec,
    quat_multiply,
    quat_to_matrix,
    quat_to_rotvec,
)

GRAVITY_M_S2 = 9.81


@dataclasses.dataclass(frozen=True)
class ApparatusConfig:
    """The tracking apparatus's parameters (see `APPARATUS_PARAMETERS` for their sources)."""

    camera_hz: float = 30.0
    """Depth camera frame rate."""
    latency_s: float = 0.035
    """From a frame's capture to its position reaching the runtime."""
    position_noise_mm: float = 0.3
    """White noise on the tracked tip, SD per axis."""
    dropout_rate: float = 0.01
    """Probability that a frame loses the marker."""
    imu_hz: float = 100.0
    """IMU sample rate."""
    gyro_noise_deg_s: float = 0.05
    """Gyro white noise, SD per axis and sample."""
    gyro_bias_deg_s: float = 0.3
    """SD of the gyro's constant bias per axis (what remains after calibration at power-on)."""
    accel_noise_m_s2: float = 0.04
    """Accelerometer white noise, SD per axis and sample."""

    def __post_init__(self):
        check_field_types(self)  # finite numbers
        for field in dataclasses.fields(self):
            if getattr(self, field.name) < 0:
                raise ValueError(f"{field.name}: must be non-negative, got {getattr(self, field.name)}")
        for name in ("camera_hz", "imu_hz"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: must be positive")
        if self.dropout_rate >= 1:
            raise ValueError(f"dropout_rate: must be below 1, got {self.dropout_rate}")


DEFAULT_APPARATUS = ApparatusConfig()
"""The apparatus the simulated study uses unless told otherwise."""

APPARATUS_PARAMETERS: dict[str, str] = {
    "camera_hz": "RealSense D400 colour and depth at 30 fps (a common configuration; Intel D400 datasheet)",
    "latency_s": "capture to host, about one frame plus processing; assumed (swept)",
    "position_noise_mm": "SD of the tracked tip centre per frame; assumed (swept): the D400's depth RMS "
    "error is under 2% of range for a plane (Intel), and the fitted ball centre averages many pixels",
    "dropout_rate": "frames without the marker (occlusion by the hand, motion blur); assumed",
    "imu_hz": "the IMU's stream rate: 100 Hz, common for MPU-6050-class sensors over serial (up to 1 kHz)",
    "gyro_noise_deg_s": "MPU-6050 gyro total RMS noise 0.05 deg/s at 100 Hz bandwidth (InvenSense datasheet)",
    "gyro_bias_deg_s": "residual gyro bias after a power-on calibration; assumed (the uncalibrated "
    "zero-rate output is up to 20 deg/s: InvenSense datasheet)",
    "accel_noise_m_s2": "MPU-6050 accelerometer noise density 400 ug/sqrt(Hz): about 0.04 m/s^2 at 100 Hz",
}


def _slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    """Spherical interpolation from q0 (s = 0) to q1 (s = 1), the shorter way."""
    delta = quat_multiply(quat_conjugate(q0), q1)
    if delta[0] < 0:
        delta = -delta
    return quat_multiply(q0, quat_from_rotvec(s * quat_to_rotvec(delta)))


class HandHistory:
    """The true hand's samples over time, interpolated: position linearly, orientation by slerp."""

    def __init__(self):
        self.t: list[float] = []
        self.position: list[np.ndarray] = []
        self.quat: list[np.ndarray] = []

    def add(self, t_s: float, position_mm: np.ndarray, quat_wxyz: np.ndarray) -> None:
        """Appends a sample (times must not decrease; a repeated time replaces the last sample)."""
        if self.t and t_s <= self.t[-1]:
            self.position[-1], self.quat[-1] = np.asarray(position_mm, float), np.asarray(quat_wxyz, float)
            return
        self.t.append(float(t_s))
        self.position.append(np.asarray(position_mm, float))
        self.quat.append(np.asarray(quat_wxyz, float))

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(position, orientation) at `t_s`, held at the ends."""
        i = bisect.bisect_right(self.t, t_s)
        if i == 0:
            return self.position[0], self.quat[0]
        if i == len(self.t):
            return self.position[-1], self.quat[-1]
        t0, t1 = self.t[i - 1], self.t[i]
        s = (t_s - t0) / (t1 - t0)
        position = self.position[i - 1] + s * (self.position[i] - self.position[i - 1])
        return position, _slerp(self.quat[i - 1], self.quat[i], s)


class TrackedHand(Device):
    """A hand (any `Device` giving the true pose, such as a `SimulatedParticipant`) seen through the apparatus.

    Args:
        hand: the device whose samples are the true hand.
        config: the apparatus.
        seed: seed of the noise, the dropouts and the gyro bias.

    Attributes:
        tracking_errors_mm: per reported sample with a position, its distance from the true hand
            at the moment it is reported (the apparatus's error: latency, noise and filter lag).
    """

    name = "tracked hand"

    def __init__(self, hand: Device, config: ApparatusConfig | None = None, seed: int = 0):
        self.hand = hand
        self.config = config if config is not None else ApparatusConfig()
        self._rng = np.random.default_rng(seed)
        c = self.config
        self.gyro_bias_rad_s = np.radians(self._rng.normal(0.0, c.gyro_bias_deg_s, size=3))
        """The gyro's constant bias per axis, drawn at construction."""
        self._history = HandHistory()
        self._filter = OneEuroFilter(**POSITION_FILTER)
        self._estimator = OrientationEstimator(nominal_rate_hz=c.imu_hz)
        self._frame = 0
        self._imu = 0
        self._frame_time_s: float | None = None
        self._position: np.ndarray | None = None
        self._imu_time_s: float | None = None
        self._last_imu_quat: np.ndarray | None = None
        self._orientation: np.ndarray | None = None
        self.tracking_errors_mm: list[float] = []
        self.frames = 0
        self.frames_lost = 0

    def _camera(self, now_s: float) -> None:
        c = self.config
        while (self._frame / c.camera_hz) + c.latency_s <= now_s + 1e-9:
            t = self._frame / c.camera_hz
            self._frame += 1
            self.frames += 1
            if self._rng.random() < c.dropout_rate:
                self.frames_lost += 1
                self._filter.reset()
                self._frame_time_s, self._position = t, None
                continue
            true, _ = self._history.at(t)
            measured = true + self._rng.normal(0.0, c.position_noise_mm, size=3)
            self._frame_time_s, self._position = t, self._filter(measured, t)

    def _inertial(self, now_s: float) -> None:
        c = self.config
        period = 1.0 / c.imu_hz
        while self._imu * period <= now_s + 1e-9:
            t = self._imu * period
            self._imu += 1
            q0 = self._last_imu_quat if self._last_imu_quat is not None else self._history.at(t - period)[1]
            _, q1 = self._history.at(t)
            self._last_imu_quat = q1
            delta = quat_multiply(quat_conjugate(q0), q1)
            if delta[0] < 0:
                delta = -delta
            gyro = quat_to_rotvec(delta) / period + self.gyro_bias_rad_s
            gyro = gyro + np.radians(self._rng.normal(0.0, c.gyro_noise_deg_s, size=3))
            accel = quat_to_matrix(q1).T @ np.array([0.0, 0.0, GRAVITY_M_S2])
            accel = accel + self._rng.normal(0.0, c.accel_noise_m_s2, size=3)
            self._orientation = self._estimator.update(RawImuRecord(t, gyro, accel))
            self._imu_time_s = t

    def latest(self) -> ControllerSample | None:
        """What the apparatus reports now: the newest arrived frame, filtered, and the IMU's estimate."""
        true = self.hand.latest()
        if true is None:
            return None
        now = true.timestamp_s
        self._history.add(now, true.position_mm, true.orientation_wxyz)
        if self._frame_time_s is None and self.frames == 0:
            # The apparatus was running before the session: its newest frame has already arrived.
            self._frame = math.floor((now - self.config.latency_s) * self.config.camera_hz + 1e-9)
            self._imu = math.floor(now * self.config.imu_hz + 1e-9)
        self._camera(now)
        self._inertial(now)
        if self._frame_time_s is None:
            return None
        if self._position is not None:
            self.tracking_errors_mm.append(float(np.linalg.norm(self._position - true.position_mm)))
        return ControllerSample(
            timestamp_s=min(self._frame_time_s, self._imu_time_s if self._imu_time_s is not None else now),
            position_mm=self._position,
            orientation_wxyz=self._orientation,
            clutch=true.clutch,
            grip=true.grip,
            request_auto=true.request_auto,
            fault="marker lost" if self._position is None else None,
        )

    def summary(self) -> dict:
        """The apparatus and how it did, for results.json."""
        errors = np.asarray(self.tracking_errors_mm)
        return {
            "config": dataclasses.asdict(self.config),
            "frames": self.frames,
            "frames_lost": self.frames_lost,
            "tracking_rmse_mm": float(np.sqrt(np.mean(errors**2))) if errors.size else None,
        }
