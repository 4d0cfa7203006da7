"""The controller's filters: One Euro on vectors and quaternions, the Kalman option, quaternion maths."""

import numpy as np
import pytest

from teleop.filters import ConstantVelocityKalman, OneEuroFilter, QuaternionOneEuroFilter
from teleop.rotations import (
    quat_angle_deg,
    quat_conjugate,
    quat_from_matrix,
    quat_from_rotvec,
    quat_multiply,
    quat_to_matrix,
    quat_to_rotvec,
)

RATE_HZ = 100.0


def _times(n):
    return np.arange(n) / RATE_HZ


def test_quaternion_helpers_agree_with_matrices():
    rng = np.random.default_rng(0)
    for _ in range(50):
        a = quat_from_rotvec(rng.normal(size=3))
        b = quat_from_rotvec(rng.normal(size=3))
        np.testing.assert_allclose(
            quat_to_matrix(quat_multiply(a, b)), quat_to_matrix(a) @ quat_to_matrix(b), atol=1e-12
        )
        recovered = quat_from_matrix(quat_to_matrix(a))
        assert quat_angle_deg(recovered, a) < 1e-6
        rotvec = rng.normal(size=3)
        rotvec *= min(1.0, 3.0 / np.linalg.norm(rotvec))  # angle below pi
        np.testing.assert_allclose(quat_to_rotvec(quat_from_rotvec(rotvec)), rotvec, atol=1e-9)
        np.testing.assert_allclose(quat_multiply(a, quat_conjugate(a)), [1, 0, 0, 0], atol=1e-12)
    assert quat_angle_deg(quat_from_rotvec([0, 0, np.pi / 2]), [1, 0, 0, 0]) == pytest.approx(90.0)


def test_one_euro_follows_a_step_and_settles():
    one_euro = OneEuroFilter(min_cutoff_hz=1.0, beta=0.05)
    outputs = [one_euro(np.zeros(3), t) for t in _times(10)]
    outputs += [one_euro(np.array([10.0, 0.0, 0.0]), t) for t in _times(200)[10:]]
    outputs = np.array(outputs)
    np.testing.assert_allclose(outputs[:10], 0.0)
    assert 0.0 < outputs[10, 0] < 10.0  # smoothed, not passed through
    assert np.all(np.diff(outputs[:, 0]) >= -1e-12)  # no overshoot or ringing
    assert outputs[60, 0] > 9.5  # within 5 % half a second after the step
    assert abs(outputs[-1, 0] - 10.0) < 1e-3


def test_one_euro_reduces_noise_on_a_still_point():
    rng = np.random.default_rng(1)
    truth = np.array([5.0, -3.0, 400.0])
    noisy = truth + rng.normal(scale=1.0, size=(500, 3))
    one_euro = OneEuroFilter(min_cutoff_hz=1.0, beta=0.01)
    filtered = np.array([one_euro(x, t) for x, t in zip(noisy, _times(500), strict=True)])
    raw_std = np.std(noisy[100:] - truth)
    filtered_std = np.std(filtered[100:] - truth)
    assert filtered_std < 0.3 * raw_std


def test_one_euro_lag_on_a_ramp_is_bounded_and_shrinks_with_beta():
    speed_mm_s = 100.0
    times = _times(300)
    ramp = np.stack([speed_mm_s * times, np.zeros_like(times), np.zeros_like(times)], axis=1)

    def final_lag(beta):
        one_euro = OneEuroFilter(min_cutoff_hz=1.0, beta=beta)
        filtered = np.array([one_euro(x, t) for x, t in zip(ramp, times, strict=True)])
        return ramp[-1, 0] - filtered[-1, 0]

    lag_slow, lag_fast = final_lag(0.0), final_lag(0.05)
    # A first-order low-pass at cutoff fc lags a ramp by speed / (2 pi fc), about 16 mm at 1 Hz.
    assert 0 < lag_slow < 1.1 * speed_mm_s / (2 * np.pi)
    assert 0 < lag_fast < 0.3 * lag_slow


def test_one_euro_ignores_repeated_timestamps_and_resets():
    one_euro = OneEuroFilter()
    one_euro(np.array([1.0]), 0.0)
    assert one_euro(np.array([100.0]), 0.0)[0] == 1.0
    one_euro.reset()
    assert one_euro(np.array([100.0]), 0.0)[0] == 100.0
    with pytest.raises(ValueError, match="min_cutoff_hz"):
        OneEuroFilter(min_cutoff_hz=0.0)
    with pytest.raises(ValueError, match="beta"):
        QuaternionOneEuroFilter(beta=-1.0)


def test_quaternion_one_euro_smooths_jitter_and_keeps_its_hemisphere():
    rng = np.random.default_rng(2)
    truth = quat_from_rotvec([0.3, -0.2, 1.0])
    one_euro = QuaternionOneEuroFilter(min_cutoff_hz=1.0, beta=0.1)
    raw_errors, filtered_errors, previous = [], [], None
    for i, t in enumerate(_times(400)):
        sample = quat_multiply(truth, quat_from_rotvec(rng.normal(scale=np.radians(1.0), size=3)))
        if i % 2:
            sample = -sample  # the same rotation from the other hemisphere
        estimate = one_euro(sample, t)
        assert abs(np.linalg.norm(estimate) - 1.0) < 1e-9
        if previous is not None:
            assert np.dot(previous, estimate) > 0.99  # continuous, never flips sign
        previous = estimate
        if i >= 100:
            raw_errors.append(quat_angle_deg(sample, truth))
            filtered_errors.append(quat_angle_deg(estimate, truth))
    assert np.mean(filtered_errors) < 0.3 * np.mean(raw_errors)


def test_quaternion_one_euro_follows_a_turn():
    one_euro = QuaternionOneEuroFilter(min_cutoff_hz=1.0, beta=0.5)
    times = _times(300)
    rate = np.radians(90.0)  # rad/s about z
    for t in times:
        estimate = one_euro(quat_from_rotvec([0, 0, rate * t]), t)
    truth = quat_from_rotvec([0, 0, rate * times[-1]])
    assert quat_angle_deg(estimate, truth) < 5.0
    for t in times[-1] + _times(200)[1:]:  # hold still: converge
        estimate = one_euro(truth, t)
    assert quat_angle_deg(estimate, truth) < 0.01


def test_kalman_tracks_a_ramp_without_lag_and_reduces_noise():
    rng = np.random.default_rng(3)
    times = _times(400)
    truth = np.stack([50.0 * times, -20.0 * times, 300.0 + 0 * times], axis=1)
    noisy = truth + rng.normal(scale=1.0, size=truth.shape)
    kalman = ConstantVelocityKalman(measurement_std=1.0, acceleration_std=50.0)
    filtered = np.array([kalman(x, t) for x, t in zip(noisy, times, strict=True)])
    errors = filtered[100:] - truth[100:]
    assert abs(np.mean(errors[:, 0])) < 0.2  # no steady lag on a constant velocity
    assert np.std(errors) < 0.5 * np.std(noisy[100:] - truth[100:])
    extrapolated = kalman.predict(times[-1] + 0.1)
    np.testing.assert_allclose(extrapolated, truth[-1] + 0.1 * np.array([50.0, -20.0, 0.0]), atol=1.5)
    with pytest.raises(ValueError, match="measurement_std"):
        ConstantVelocityKalman(measurement_std=0.0)
