"""Filters for the controller's samples: One Euro (positions and quaternions) and a Kalman option.

The One Euro filter (Casiez, Roussel and Vogel, CHI 2012) is a low-pass filter whose cutoff
rises with the signal's speed: still hands get heavy smoothing (no jitter), fast moves get
little (no lag). The quaternion variant filters on the tangent space of the current estimate,
so its output stays a unit quaternion on one hemisphere. The constant-velocity Kalman filter
is the alternative for positions when a noise model is known.

Quaternions are (w, x, y, z) throughout, as in `teleop.devices.base.ControllerSample`
(their maths: `teleop.rotations`). All filters are plain Python objects fed one sample at
a time with its timestamp; none keeps a clock of its own.
"""

from __future__ import annotations

import math

import numpy as np

from teleop.rotations import quat_conjugate, quat_from_rotvec, quat_multiply, quat_to_rotvec

# --- One Euro filter ----------------------------------------------------------------------


def _smoothing_factor(cutoff_hz: float, dt_s: float) -> float:
    """The exponential smoothing factor of a first-order low-pass at `cutoff_hz` over `dt_s`."""
    tau = 1.0 / (2.0 * math.pi * cutoff_hz)
    return 1.0 / (1.0 + tau / dt_s)


def _check_one_euro_parameters(min_cutoff_hz: float, beta: float, derivative_cutoff_hz: float) -> None:
    if not (math.isfinite(min_cutoff_hz) and min_cutoff_hz > 0):
        raise ValueError(f"min_cutoff_hz: must be positive, got {min_cutoff_hz}")
    if not (math.isfinite(beta) and beta >= 0):
        raise ValueError(f"beta: must be non-negative, got {beta}")
    if not (math.isfinite(derivative_cutoff_hz) and derivative_cutoff_hz > 0):
        raise ValueError(f"derivative_cutoff_hz: must be positive, got {derivative_cutoff_hz}")


class OneEuroFilter:
    """The One Euro filter for a vector (a position in mm, say), with an isotropic speed.

    The cutoff is `min_cutoff_hz + beta * |speed|`, the speed being the low-passed derivative's
    norm (units per second), so a 3-D point is smoothed the same whichever way it moves.

    Args:
        min_cutoff_hz: cutoff while still; lower means less jitter and more lag when slow.
        beta: how fast the cutoff rises with speed (Hz per unit/s); higher means less lag.
        derivative_cutoff_hz: cutoff of the derivative's own low-pass.
    """

    def __init__(self, min_cutoff_hz: float = 1.0, beta: float = 0.01, derivative_cutoff_hz: float = 1.0):
        _check_one_euro_parameters(min_cutoff_hz, beta, derivative_cutoff_hz)
        self.min_cutoff_hz = min_cutoff_hz
        self.beta = beta
        self.derivative_cutoff_hz = derivative_cutoff_hz
        self.reset()

    def reset(self) -> None:
        """Forgets the past: the next sample passes through unchanged."""
        self._value: np.ndarray | None = None
        self._derivative: np.ndarray | None = None
        self._timestamp_s: float | None = None

    def __call__(self, value: np.ndarray, timestamp_s: float) -> np.ndarray:
        """Filters one sample taken at `timestamp_s` (s); returns the filtered value.

        A sample that is not newer than the previous one leaves the state as it is.
        """
        value = np.asarray(value, dtype=np.float64)
        if self._value is None:
            self._value, self._derivative, self._timestamp_s = value.copy(), np.zeros_like(value), timestamp_s
            return value.copy()
        if value.shape != self._value.shape:
            raise ValueError(f"OneEuroFilter: sample of shape {value.shape}, expected {self._value.shape}")
        dt_s = timestamp_s - self._timestamp_s
        if not dt_s > 0:
            return self._value.copy()
        derivative = (value - self._value) / dt_s
        alpha_derivative = _smoothing_factor(self.derivative_cutoff_hz, dt_s)
        self._derivative = self._derivative + alpha_derivative * (derivative - self._derivative)
        cutoff_hz = self.min_cutoff_hz + self.beta * float(np.linalg.norm(self._derivative))
        self._value = self._value + _smoothing_factor(cutoff_hz, dt_s) * (value - self._value)
        self._timestamp_s = timestamp_s
        return self._value.copy()


class QuaternionOneEuroFilter:
    """The One Euro filter for orientations (wxyz unit quaternions), on the tangent space.

    Each step takes the rotation from the estimate to the new sample as a rotation vector
    (the shorter way, so `q` and `-q` are the same sample), low-passes the angular velocity
    it implies, and moves the estimate a fraction of that rotation along the geodesic. The
    output is a unit quaternion that never flips hemisphere between steps.

    Args:
        min_cutoff_hz: cutoff while still.
        beta: how fast the cutoff rises with angular speed (Hz per rad/s).
        derivative_cutoff_hz: cutoff of the angular velocity's low-pass.
    """

    def __init__(self, min_cutoff_hz: float = 1.0, beta: float = 0.3, derivative_cutoff_hz: float = 1.0):
        _check_one_euro_parameters(min_cutoff_hz, beta, derivative_cutoff_hz)
        self.min_cutoff_hz = min_cutoff_hz
        self.beta = beta
        self.derivative_cutoff_hz = derivative_cutoff_hz
        self.reset()

    def reset(self) -> None:
        """Forgets the past: the next sample passes through unchanged."""
        self._quat: np.ndarray | None = None
        self._angular_velocity = np.zeros(3)
        self._timestamp_s: float | None = None

    def __call__(self, quat_wxyz: np.ndarray, timestamp_s: float) -> np.ndarray:
        """Filters one orientation sample taken at `timestamp_s` (s); returns the estimate."""
        quat = np.asarray(quat_wxyz, dtype=np.float64)
        quat = quat / np.linalg.norm(quat)
        if self._quat is None:
            self._quat, self._timestamp_s = quat, timestamp_s
            return quat.copy()
        dt_s = timestamp_s - self._timestamp_s
        if not dt_s > 0:
            return self._quat.copy()
        # The rotation from the estimate to the sample, in the estimate's (body) frame.
        error_rotvec = quat_to_rotvec(quat_multiply(quat_conjugate(self._quat), quat))
        alpha_derivative = _smoothing_factor(self.derivative_cutoff_hz, dt_s)
        self._angular_velocity += alpha_derivative * (error_rotvec / dt_s - self._angular_velocity)
        cutoff_hz = self.min_cutoff_hz + self.beta * float(np.linalg.norm(self._angular_velocity))
        step = quat_from_rotvec(_smoothing_factor(cutoff_hz, dt_s) * error_rotvec)
        self._quat = quat_multiply(self._quat, step)
        self._quat /= np.linalg.norm(self._quat)
        self._timestamp_s = timestamp_s
        return self._quat.copy()


# --- Constant-velocity Kalman filter ------------------------------------------------------


class ConstantVelocityKalman:
    """A Kalman filter for a 3-D point moving at a nearly constant velocity.

    The state is (position, velocity) per axis, the axes independent; the motion model is a
    white-noise acceleration of spectral density `acceleration_std ** 2`, the measurement a
    position with noise `measurement_std`. Units are the caller's (mm and mm/s^2, say).

    Args:
        measurement_std: standard deviation of a measured position.
        acceleration_std: standard deviation of the unmodelled acceleration (per sqrt(s)).
    """

    def __init__(self, measurement_std: float = 1.0, acceleration_std: float = 2000.0):
        if not (math.isfinite(measurement_std) and measurement_std > 0):
            raise ValueError(f"measurement_std: must be positive, got {measurement_std}")
        if not (math.isfinite(acceleration_std) and acceleration_std > 0):
            raise ValueError(f"acceleration_std: must be positive, got {acceleration_std}")
        self.measurement_std = measurement_std
        self.acceleration_std = acceleration_std
        self.reset()

    def reset(self) -> None:
        """Forgets the past: the next measurement initialises the state."""
        self._state: np.ndarray | None = None  # (3, 2): position, velocity per axis
        self._covariance: np.ndarray | None = None  # (2, 2), shared by the axes
        self._timestamp_s: float | None = None

    def _predict(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        transition = np.array([[1.0, dt_s], [0.0, 1.0]])
        q = self.acceleration_std**2
        process_noise = q * np.array([[dt_s**3 / 3.0, dt_s**2 / 2.0], [dt_s**2 / 2.0, dt_s]])
        state = self._state @ transition.T
        covariance = transition @ self._covariance @ transition.T + process_noise
        return state, covariance

    def __call__(self, measurement: np.ndarray, timestamp_s: float) -> np.ndarray:
        """Fuses one (3,) position measured at `timestamp_s` (s); returns the filtered position."""
        measurement = np.asarray(measurement, dtype=np.float64)
        if measurement.shape != (3,):
            raise ValueError(f"ConstantVelocityKalman: expected a (3,) measurement, got shape {measurement.shape}")
        if self._state is None:
            self._state = np.stack([measurement, np.zeros(3)], axis=1)
            # An unknown velocity: wide enough for a hand at 1 m/s.
            self._covariance = np.diag([self.measurement_std**2, 1000.0**2])
            self._timestamp_s = timestamp_s
            return measurement.copy()
        dt_s = timestamp_s - self._timestamp_s
        if not dt_s > 0:
            return self._state[:, 0].copy()
        state, covariance = self._predict(dt_s)
        innovation_variance = covariance[0, 0] + self.measurement_std**2
        gain = covariance[:, 0] / innovation_variance  # (2,)
        innovation = measurement - state[:, 0]  # (3,)
        self._state = state + innovation[:, None] * gain[None, :]
        self._covariance = covariance - np.outer(gain, covariance[0, :])
        self._timestamp_s = timestamp_s
        return self._state[:, 0].copy()

    def predict(self, timestamp_s: float) -> np.ndarray | None:
        """The position extrapolated to `timestamp_s` without a measurement (None before any)."""
        if self._state is None:
            return None
        dt_s = max(0.0, timestamp_s - self._timestamp_s)
        return self._state[:, 0] + dt_s * self._state[:, 1]
