"""The simulated apparatus: a known hand path through the depth camera, the IMU and the handheld's filters."""

import math

import numpy as np
import pytest

from teleop.devices.base import ControllerSample, Device
from teleop.rotations import quat_from_rotvec, quat_to_rotvec
from teleop.session_log import controller_travel_mm
from teleop.study.apparatus import ApparatusConfig, HandHistory, TrackedHand

TICK_S = 0.02
QUIET = ApparatusConfig(position_noise_mm=0.0, dropout_rate=0.0, gyro_noise_deg_s=0.0, gyro_bias_deg_s=0.0,
                        accel_noise_m_s2=0.0)  # fmt: skip


class PathHand(Device):
    """A hand on a scripted path: position and yaw as functions of the time its clock gives."""

    def __init__(self, position, yaw_rad=lambda t: 0.0):
        self.position, self.yaw_rad, self.now = position, yaw_rad, 0.0

    def latest(self) -> ControllerSample:
        return ControllerSample(
            timestamp_s=self.now,
            position_mm=np.asarray(self.position(self.now), float),
            orientation_wxyz=quat_from_rotvec(np.array([0.0, 0.0, self.yaw_rad(self.now)])),
        )


def run(hand: PathHand, config: ApparatusConfig, duration_s: float, seed: int = 0):
    """Ticks the apparatus at 50 Hz; returns its samples (one per tick) and the device."""
    device = TrackedHand(hand, config, seed=seed)
    samples = []
    for k in range(round(duration_s / TICK_S) + 1):
        hand.now = k * TICK_S
        samples.append(device.latest())
    return samples, device


def travel(samples) -> float:
    """M of the samples, as the session log computes it (0.5 mm deadband)."""
    ticks = [
        {"type": "tick", "controller": {"position_mm": None if s.position_mm is None else list(s.position_mm)}}
        for s in samples
    ]
    return controller_travel_mm(ticks)


def straight(t):
    """100 mm along x at 50 mm/s from t = 0.5 s, then still."""
    return np.array([50.0 * min(max(t - 0.5, 0.0), 2.0), 0.0, 200.0])


def test_m_of_a_straight_stroke_through_the_filters_is_its_length():
    samples, _ = run(PathHand(straight), QUIET, 5.0)
    # The One Euro filter on a ramp is monotone and settles (time constant 0.16 s): M is the
    # stroke's 100 mm less at most the 0.5 mm deadband's last, uncounted part.
    assert 99.5 <= travel(samples) <= 100.0 + 1e-9
    assert samples[-1].position_mm == pytest.approx([100.0, 0.0, 200.0], abs=1e-3)


def test_tracking_noise_adds_to_m_and_the_error_is_measured():
    quiet, _ = run(PathHand(straight), QUIET, 5.0)
    noisy, device = run(PathHand(straight), ApparatusConfig(position_noise_mm=1.0, dropout_rate=0.0), 5.0)
    assert travel(quiet) < travel(noisy) < 1.3 * travel(quiet)
    rmse = math.sqrt(np.mean(np.square(device.tracking_errors_mm)))
    assert device.summary()["tracking_rmse_mm"] == pytest.approx(rmse)
    assert 0.1 < rmse < 10.0


def test_latency_delays_the_reported_movement():
    config = ApparatusConfig(latency_s=0.1, position_noise_mm=0.0, dropout_rate=0.0)
    samples, _ = run(PathHand(straight), config, 2.0)
    first_moved = next(k * TICK_S for k, s in enumerate(samples) if s.position_mm[0] > 1e-9)
    # The first frame after the start at 0.5 s is captured at 16/30 s and arrives 0.1 s later.
    assert first_moved == pytest.approx(math.ceil((16 / 30 + 0.1) / TICK_S) * TICK_S)
    assert all(k * TICK_S - s.timestamp_s >= 0.1 - 1e-9 for k, s in enumerate(samples))


def test_dropouts_lose_the_marker_with_their_rate():
    samples, device = run(PathHand(straight), ApparatusConfig(dropout_rate=0.5), 10.0)
    assert 0.4 < device.frames_lost / device.frames < 0.6
    lost = [s for s in samples if s.position_mm is None]
    assert lost and all(s.fault == "marker lost" for s in lost)


def test_imu_fusion_follows_a_rotation_and_drifts_with_the_gyro_bias():
    def yaw(t):
        return math.radians(90.0) * min(t / 2.0, 1.0)

    samples, _ = run(PathHand(lambda t: np.zeros(3), yaw), QUIET, 3.0)
    assert math.degrees(quat_to_rotvec(samples[-1].orientation_wxyz)[2]) == pytest.approx(90.0, abs=1.0)
    # Still, with a biased gyro: without a magnetometer, yaw integrates the bias.
    biased = ApparatusConfig(gyro_noise_deg_s=0.0, gyro_bias_deg_s=1.0, accel_noise_m_s2=0.0)
    samples, device = run(PathHand(lambda t: np.zeros(3)), biased, 10.0, seed=4)
    drift = quat_to_rotvec(samples[-1].orientation_wxyz)[2]
    assert drift == pytest.approx(device.gyro_bias_rad_s[2] * 10.0, rel=0.1)


def test_history_interpolates_and_holds_at_the_ends():
    history = HandHistory()
    history.add(0.0, np.zeros(3), quat_from_rotvec(np.zeros(3)))
    history.add(1.0, np.array([10.0, 0.0, 0.0]), quat_from_rotvec(np.array([0.0, 0.0, math.pi / 2])))
    position, quat = history.at(0.25)
    assert position == pytest.approx([2.5, 0.0, 0.0]) and quat_to_rotvec(quat)[2] == pytest.approx(math.pi / 8)
    assert history.at(-1.0)[0] == pytest.approx([0.0, 0.0, 0.0]) and history.at(5.0)[0][0] == 10.0


@pytest.mark.parametrize(
    "field, value, message",
    [("position_noise_mm", -1.0, "position_noise_mm: must be"), ("camera_hz", 0.0, "camera_hz: must be positive"),
     ("dropout_rate", 1.0, "dropout_rate: must be below 1"), ("latency_s", math.nan, "latency_s: must be")],
)  # fmt: skip
def test_bad_apparatus_values_are_named(field, value, message):
    with pytest.raises(ValueError, match=message):
        ApparatusConfig(**{field: value})
