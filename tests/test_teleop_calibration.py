"""Camera-to-scene calibration: the fit recovers known transforms; files and the command."""

import json

import numpy as np
import pytest

from teleop.calibration import (
    CalibrationError,
    CameraToScene,
    board_corner_points,
    calibrate_main,
    fit_camera_to_scene,
    load_point_pairs,
    load_scene_points,
    save_point_pairs,
)
from teleop.devices.base import ControllerSample, Device
from teleop.rotations import quat_angle_deg, quat_from_rotvec, quat_to_matrix

ROTATION = quat_to_matrix(quat_from_rotvec([0.4, -2.1, 0.7]))
TRANSLATION = np.array([120.0, -35.0, 480.0])


def _workspace_error_mm(calibration):
    """The largest error of the calibration over the workspace above the board (0 to 60 mm up)."""
    grid = np.stack(np.meshgrid(np.linspace(-50, 50, 5), np.linspace(-40, 40, 5), np.linspace(0, 60, 4)), -1).reshape(
        -1, 3
    )
    return float(np.linalg.norm(calibration.apply(_camera_points(grid)) - grid, axis=1).max())


def _camera_points(scene, scale=1.0):
    """Scene points seen from the camera: the inverse of p_scene = s R p_camera + t."""
    return (scene - TRANSLATION) @ ROTATION / scale


def test_fit_recovers_a_known_rigid_transform_exactly():
    rng = np.random.default_rng(0)
    scene = rng.uniform(-60, 60, size=(6, 3))
    calibration = fit_camera_to_scene(_camera_points(scene), scene)
    np.testing.assert_allclose(calibration.rotation, ROTATION, atol=1e-9)
    np.testing.assert_allclose(calibration.translation_mm, TRANSLATION, atol=1e-6)
    assert calibration.rms_mm < 1e-6 and calibration.scale == 1.0 and calibration.num_points == 6


def test_fit_with_noise_and_four_coplanar_corners():
    rng = np.random.default_rng(1)
    names, scene = board_corner_points()
    assert len(names) == 4 and np.all(scene[:, 2] == scene[0, 2])  # coplanar: no reflection ambiguity left
    camera = _camera_points(scene) + rng.normal(scale=0.5, size=scene.shape)
    calibration = fit_camera_to_scene(camera, scene)
    assert quat_angle_deg(calibration.rotation_wxyz, CameraToScene(ROTATION, TRANSLATION).rotation_wxyz) < 1.5
    assert _workspace_error_mm(calibration) < 2.0  # measured: about 1 mm from 0.5 mm noise at 4 corners
    assert 0.1 < calibration.rms_mm < 1.0
    np.testing.assert_allclose(calibration.apply(camera), scene, atol=2.0)


def test_similarity_fit_recovers_the_scale():
    rng = np.random.default_rng(2)
    scene = rng.uniform(-60, 60, size=(5, 3))
    calibration = fit_camera_to_scene(_camera_points(scene, scale=1.25), scene, with_scale=True)
    assert calibration.scale == pytest.approx(1.25, rel=1e-9)
    assert calibration.rms_mm < 1e-6
    assert fit_camera_to_scene(_camera_points(scene, scale=1.25), scene).rms_mm > 1.0  # rigid cannot


def test_degenerate_point_sets_are_refused():
    with pytest.raises(CalibrationError, match="at least 3"):
        fit_camera_to_scene(np.zeros((2, 3)), np.zeros((2, 3)))
    line = np.outer(np.arange(4.0), [1.0, 2.0, 0.5])
    with pytest.raises(CalibrationError, match="on a line"):
        fit_camera_to_scene(line, line)
    with pytest.raises(CalibrationError, match="shapes"):
        fit_camera_to_scene(np.zeros((4, 3)), np.zeros((5, 3)))


def test_calibration_json_round_trip_and_bad_files(tmp_path):
    calibration = fit_camera_to_scene(_camera_points(np.eye(3) * 50), np.eye(3) * 50)
    path = tmp_path / "calibration.json"
    calibration.to_json(path)
    loaded = CameraToScene.from_json(path)
    np.testing.assert_allclose(loaded.rotation, calibration.rotation)
    np.testing.assert_allclose(loaded.translation_mm, calibration.translation_mm)
    orientation = quat_from_rotvec([0.1, 0.2, 0.3])
    expected = quat_to_matrix(calibration.rotation_wxyz) @ quat_to_matrix(orientation)
    np.testing.assert_allclose(quat_to_matrix(loaded.apply_orientation(orientation)), expected, atol=1e-9)
    data = json.loads(path.read_text())
    for name, edit, message in (
        ("skewed.json", {"rotation": [[1, 0.1, 0], [0, 1, 0], [0, 0, 1]]}, "not a rotation"),
        ("mirror.json", {"rotation": [[-1, 0, 0], [0, 1, 0], [0, 0, 1]]}, "not a rotation"),
        ("short.json", {"translation_mm": [1, 2]}, "translation_mm"),
        ("future.json", {"version": 99}, "version 99"),
        ("other.json", {"format": "something else"}, "not a camera-to-scene calibration"),
    ):
        (tmp_path / name).write_text(json.dumps(data | edit))
        with pytest.raises(CalibrationError, match=rf"calibration file .*{name}.*{message}"):
            CameraToScene.from_json(tmp_path / name)
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(CalibrationError, match=r"broken\.json: not readable JSON"):
        CameraToScene.from_json(tmp_path / "broken.json")
    with pytest.raises(CalibrationError, match="not found"):
        CameraToScene.from_json(tmp_path / "absent.json")


def test_point_files_csv_and_json(tmp_path):
    rng = np.random.default_rng(3)
    scene = rng.uniform(-50, 50, size=(4, 3))
    camera = _camera_points(scene)
    save_point_pairs(tmp_path / "pairs.csv", camera, scene, ["a", "b", "c", "d"])
    loaded_camera, loaded_scene = load_point_pairs(tmp_path / "pairs.csv")
    np.testing.assert_allclose(loaded_camera, camera, atol=1e-3)
    np.testing.assert_allclose(loaded_scene, scene, atol=1e-3)
    (tmp_path / "pairs.json").write_text(
        json.dumps({"pairs": [{"camera_mm": list(c), "scene_mm": list(s)} for c, s in zip(camera, scene, strict=True)]})
    )
    np.testing.assert_allclose(load_point_pairs(tmp_path / "pairs.json")[1], scene)
    (tmp_path / "bad.csv").write_text("1,2,3,4,5,6\n1,2,3,4,5,x\n")
    with pytest.raises(CalibrationError, match=r"bad\.csv, line 2: not a number"):
        load_point_pairs(tmp_path / "bad.csv")
    (tmp_path / "short.csv").write_text("1,2,3,4,5\n")
    with pytest.raises(CalibrationError, match=r"short\.csv, line 1: expected 6 numbers"):
        load_point_pairs(tmp_path / "short.csv")
    (tmp_path / "points.json").write_text(
        json.dumps({"corner 1": [0, 0, 5], "corner 2": [76, 0, 5], "corner 3": [0, 60, 5]})
    )
    names, points = load_scene_points(tmp_path / "points.json")
    assert names == ["corner 1", "corner 2", "corner 3"] and points.shape == (3, 3)
    (tmp_path / "points.csv").write_text("name,x,y,z\nA,0,0,5\nB,76,0,5\nC,0,60,5\n")
    assert load_scene_points(tmp_path / "points.csv")[0] == ["A", "B", "C"]


def test_calibrate_command_from_recorded_pairs(tmp_path, capsys):
    rng = np.random.default_rng(4)
    scene = rng.uniform(-50, 50, size=(5, 3))
    save_point_pairs(tmp_path / "pairs.csv", _camera_points(scene) + rng.normal(scale=0.3, size=scene.shape), scene)
    out = tmp_path / "calibration.json"
    assert calibrate_main(["--pairs", str(tmp_path / "pairs.csv"), "--out", str(out)]) == 0
    assert "RMS residual" in capsys.readouterr().out
    assert _workspace_error_mm(CameraToScene.from_json(out)) < 2.0
    # A residual above the limit saves nothing; a missing file is a one-line error.
    assert (
        calibrate_main(
            ["--pairs", str(tmp_path / "pairs.csv"), "--out", str(tmp_path / "x.json"), "--max-rms-mm", "0.01"]
        )
        == 1
    )
    assert not (tmp_path / "x.json").exists()
    assert calibrate_main(["--pairs", str(tmp_path / "absent.csv"), "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip().endswith("absent.csv not found")
    from mjx_peg.cli import main

    assert main(["teleop", "calibrate", "--out", str(out)]) == 2  # neither --pairs nor --device
    assert capsys.readouterr().err.strip() == (
        "mjx-peg teleop: one of the arguments --pairs --device is required (see mjx-peg teleop calibrate --help)"
    )


class _TouchingHand(Device):
    """A synthetic controller whose tip rests, with tremor, on the scene point the user was asked to touch."""

    def __init__(self, scene_points, rng):
        self.scene_points, self.rng = scene_points, rng
        self.target, self.time_s = None, 0.0

    def latest(self):
        self.time_s += 0.01
        if self.target is None:
            return ControllerSample(self.time_s, None, None)
        tip = _camera_points(self.scene_points[self.target][None])[0] + self.rng.normal(scale=0.3, size=3)
        return ControllerSample(self.time_s, tip, None)


def test_calibrate_command_with_a_live_device(tmp_path, capsys):
    names, scene = board_corner_points()
    hand = _TouchingHand(scene, np.random.default_rng(5))
    prompts = []

    def prompt(text):
        prompts.append(text)
        hand.target = len(prompts) - 1  # the user touches the point asked for
        return ""

    out, pairs = tmp_path / "calibration.json", tmp_path / "pairs.csv"
    argv = ["--device", "handheld", "--out", str(out), "--save-pairs", str(pairs), "--samples", "10"]
    argv += ["--marker", "aruco", "--marker-length-mm", "25", "--controller-out", str(tmp_path / "controller.json")]
    assert calibrate_main(argv, device=hand, prompt=prompt) == 0
    assert len(prompts) == 4 and names[0] in prompts[0]
    calibration = CameraToScene.from_json(out)
    assert calibration.rms_mm < 0.5
    assert _workspace_error_mm(calibration) < 1.0
    assert load_point_pairs(pairs)[0].shape == (4, 3)
    from teleop.devices.marker import MarkerConfig

    assert MarkerConfig.from_json(tmp_path / "controller.json") == MarkerConfig(length_mm=25.0)  # the marker it used
