"""Camera input with known ground truth: recorded clips, live streams, RGB-D recordings, markers.

The end-to-end tests run the real `mjx-peg teleop` command on synthesized input
(`tests/synthetic_marker.py`: a marker moved 40 mm, then 30 mm, hidden for a second, then
rolled 30 degrees) and compare the session log with the truth.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ElementTree

import cv2
import numpy as np
import pytest
from synthetic_marker import FPS, INTRINSICS, HandMotion, MjpegServer, aruco_frame, ball_frames, write_clip

from teleop.devices.base import DeviceError, EndOfRecordingError
from teleop.devices.marker import MarkerConfig, marker_main
from teleop.devices.recording import Playback, RgbdRecording, RgbdRecordingWriter, VideoClip, is_video_clip
from teleop.devices.tracking import ArucoMarkerDetector, CameraIntrinsics, aruco_object_points, aruco_pose
from teleop.session_log import read_log, trial_metrics

SCALE = 0.5  # the CLI's default motion scaling
SMALL = CameraIntrinsics(320, 240, 300.0, 300.0, 159.5, 119.5, distortion_model="none")


class ManualClock:
    """A clock that only moves when slept on (or told to)."""

    def __init__(self):
        self.now = 100.0

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds


@pytest.fixture(scope="module")
def motion():
    return HandMotion()


@pytest.fixture(scope="module")
def marker_frames(motion):
    rng = np.random.default_rng(0)
    frames = []
    for t in np.arange(0.0, motion.duration_s, 1.0 / FPS):
        position, rotation = motion.pose(t)
        frames.append(aruco_frame(position, rotation, rng, marker_id=0, occluded=motion.occluded(t)))
    return frames


@pytest.fixture(scope="module")
def clip(tmp_path_factory, marker_frames):
    folder = tmp_path_factory.mktemp("clip")
    write_clip(folder / "clip.mp4", marker_frames)
    INTRINSICS.to_json(folder / "K.json")
    MarkerConfig(marker_id=0, length_mm=30.0).to_json(folder / "controller.json")
    return folder


def _teleop(*argv: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """Runs `mjx-peg teleop ...` as a user would (a fresh process)."""
    command = [sys.executable, "-m", "mjx_peg.cli", "teleop", *argv]
    return subprocess.run(command, capture_output=True, text=True, timeout=timeout, env=os.environ.copy())


def _angle_deg(q: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.degrees(2.0 * np.arccos(np.clip(np.abs(truth @ q), 0.0, 1.0)))


def _check_against_truth(log_path, motion: HandMotion, orientation: bool) -> dict:
    """The session log against the motion's truth; returns the measured figures."""
    records = read_log(log_path)
    ticks = [r for r in records if r["type"] == "tick"]
    tracked = [r for r in ticks if r["controller"] and r["controller"]["position_mm"] is not None]
    positions = np.array([r["controller"]["position_mm"] for r in tracked])
    truth_positions, truth_quats = motion.truth()
    # The path: every tracked point near the true path (time-free: the filter's lag along it is allowed).
    distance = np.min(np.linalg.norm(positions[:, None, :] - truth_positions[None, ::4, :], axis=-1), axis=1)
    assert SCALE * distance.max() <= 1.0, f"tracked path off by {SCALE * distance.max():.2f} mm after scaling"
    # The whole path was travelled: the last point is at the end of the motion.
    assert np.linalg.norm(positions[-1] - truth_positions[-1]) < 1.0
    figures = {"path_error_mm": float(SCALE * distance.max())}
    if orientation:
        quats = np.array([r["controller"]["orientation_wxyz"] for r in tracked])
        errors = np.array([_angle_deg(q, truth_quats[::4]).min() for q in quats])
        assert errors.max() <= 2.0, f"orientation off by {errors.max():.2f} degrees"
        assert _angle_deg(quats[-1], truth_quats[-1:])[0] <= 2.0  # the 30-degree roll was followed
        figures["orientation_error_deg"] = float(errors.max())
    # M from the filtered path, with its deadband: within 3% of the true travel.
    (metrics,) = trial_metrics(records)
    assert abs(metrics.M_mm - motion.travel_mm) <= 0.03 * motion.travel_mm, metrics.M_mm
    figures["M_mm"] = metrics.M_mm
    # The occlusion: HOLD for the marker's loss, and no jump of the tool across it.
    events = [(i, e) for i, r in enumerate(ticks) for e in r["events"]]
    lost = [i for i, e in events if e == "fault: marker lost"]
    back = [i for i, e in events if e == "recovered" and lost and i > lost[0]]
    assert lost and back, events
    held = ticks[lost[0] : back[0]]
    assert held and all(r["mode"] == "HOLD" for r in held)
    assert 0.6 <= held[-1]["t"] - held[0]["t"] <= 1.4  # about the second the marker was hidden
    tool = np.array([r["tool"]["position_mm"] for r in ticks])
    steps = np.linalg.norm(np.diff(tool, axis=0), axis=1)
    # 10 mm/s at the tool is 0.2 mm a tick; a late frame under load doubles a step (0.56 mm once in CI)
    assert steps.max() < 1.0, f"the tool jumped {steps.max():.2f} mm in one tick"
    assert np.linalg.norm(tool[back[0]] - tool[lost[0] - 1]) < 0.05
    return figures


# ---------------------------------------------------------------------------------------
# End to end: the real command on synthesized input
# ---------------------------------------------------------------------------------------
def test_webcam_session_on_a_recorded_clip(clip, motion, tmp_path):
    log = tmp_path / "session.jsonl"
    done = _teleop(
        "--device", "webcam", "--mode", "manual", "--headless", "--camera", str(clip / "clip.mp4"),
        "--intrinsics", str(clip / "K.json"), "--controller", str(clip / "controller.json"), "--log", str(log),
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    assert "controller: recorded clip" in done.stdout and "ArUco DICT_4X4_50 id 0, side 30 mm" in done.stdout
    assert "transfer 1: 1 -> 2 (manual): not done (the recording ended), M 70 mm" in done.stdout
    figures = _check_against_truth(log, motion, orientation=True)
    # Played at its own frame rate: the session lasted the clip's length, not its decoding time.
    ticks = [r for r in read_log(log) if r["type"] == "tick"]
    assert abs(ticks[-1]["wall_s"] - ticks[0]["wall_s"] - motion.duration_s) < 0.5
    assert "end of video" in ticks[-1]["events"][-1]
    print(figures)


def test_webcam_session_on_a_live_stream(marker_frames, clip, motion, tmp_path):
    log = tmp_path / "session.jsonl"
    with MjpegServer(marker_frames) as server:
        done = _teleop(
            "--device", "webcam", "--mode", "manual", "--headless", "--camera", server.url,
            "--intrinsics", str(clip / "K.json"), "--controller", str(clip / "controller.json"),
            "--log", str(log), "--time-limit", str(motion.duration_s + 2.0),
        )  # fmt: skip
    # A live stream has no end: the transfer (never attempted) runs out of time.
    assert done.returncode == 1 and "failed (time limit)" in done.stdout, done.stdout + done.stderr
    print(_check_against_truth(log, motion, orientation=True))


def test_handheld_session_on_an_rgbd_recording(motion, tmp_path):
    rng = np.random.default_rng(1)
    with RgbdRecordingWriter(tmp_path / "rgbd", SMALL) as writer:
        for t in np.arange(0.0, motion.duration_s, 1.0 / FPS):
            position, _ = motion.pose(t)
            color, depth = ball_frames(position, 10.0, rng, occluded=motion.occluded(t), intrinsics=SMALL)
            writer.add(color, depth, float(t))
    MarkerConfig(kind="color", ball_radius_mm=10.0).to_json(tmp_path / "controller.json")
    log = tmp_path / "session.jsonl"
    done = _teleop(
        "--device", "handheld", "--mode", "manual", "--headless", "--camera", str(tmp_path / "rgbd"),
        "--controller", str(tmp_path / "controller.json"), "--log", str(log),
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    assert "controller: recorded RGB-D frames" in done.stdout and "orientation from none" in done.stdout
    print(_check_against_truth(log, motion, orientation=False))


# ---------------------------------------------------------------------------------------
# The parts
# ---------------------------------------------------------------------------------------
def test_playback_anchors_paces_and_continues_a_loop():
    clock = ManualClock()
    playback = Playback(clock, clock.sleep)
    assert playback.due(0.0) == 100.0  # the first frame anchors the recording at once
    assert playback.wait(0.5, timeout_s=0.2) is False and clock.now == pytest.approx(100.2)
    assert playback.wait(0.5, timeout_s=1.0) is True and clock.now == pytest.approx(100.5)
    assert not playback.is_late(0.5, 0.05)
    clock.now = 101.0
    assert playback.is_late(0.5, 0.1)
    playback.start_over(2.0)  # a 2 s recording starts again: its time 0 is due 2 s after the first
    assert playback.due(0.0) == pytest.approx(102.0)


def test_video_clip_plays_at_its_container_times_and_ends(marker_frames, tmp_path):
    write_clip(tmp_path / "short.mp4", marker_frames[:12])
    clock = ManualClock()
    clip = VideoClip(tmp_path / "short.mp4", INTRINSICS, clock=clock, sleep=clock.sleep)
    clip.open()
    assert clip.fps == pytest.approx(FPS) and clip.frame_count == 12
    stamps = [clip.read(timeout_s=1.0).timestamp_s for _ in range(12)]
    np.testing.assert_allclose(np.diff(stamps), 1.0 / FPS, atol=1e-6)
    assert clock.now == pytest.approx(100.0 + 11 / FPS)  # it waited for each frame's time, no longer
    with pytest.raises(EndOfRecordingError, match=r"end of video .*short.mp4 \(12 frames"):
        clip.read(timeout_s=1.0)
    clip.close()
    with pytest.raises(EndOfRecordingError):
        clip.open()  # played out: a reconnect does not replay it

    looping = VideoClip(tmp_path / "short.mp4", INTRINSICS, clock=clock, sleep=clock.sleep, loop=True)
    looping.open()
    stamps = [looping.read(timeout_s=1.0).timestamp_s for _ in range(13)]
    assert stamps[12] - stamps[11] == pytest.approx(1.0 / FPS)  # the timeline goes on, no jump back
    clock.now += 0.2  # the reader fell 6 frames behind: it skips to the frame that is due
    frame = looping.read(timeout_s=1.0)
    assert looping.playback.dropped >= 3 and clock.now - frame.timestamp_s <= 2.0 / FPS + 1e-9


def test_video_clip_refuses_a_wrong_size_and_names_missing_files(marker_frames, tmp_path):
    assert is_video_clip("demo.MP4") and not is_video_clip(0) and not is_video_clip("http://host/x.mp4")
    write_clip(tmp_path / "small.avi", [cv2.resize(f, (320, 240)) for f in marker_frames[:3]])
    with pytest.raises(DeviceError, match=r"holds 320x240 frames, the intrinsics are for 640x480"):
        VideoClip(tmp_path / "small.avi", INTRINSICS).open()
    with pytest.raises(DeviceError, match=r"^video .*nothing.mp4 not found$"):
        VideoClip(tmp_path / "nothing.mp4", INTRINSICS).open()
    (tmp_path / "text.mp4").write_text("not a video")
    with pytest.raises(DeviceError, match=r"could not be opened|holds no frames"):
        VideoClip(tmp_path / "text.mp4", INTRINSICS).open()


def test_rgbd_recording_round_trips_and_bad_folders_are_named(tmp_path):
    rng = np.random.default_rng(2)
    frames = [ball_frames(np.array([0.0, 0.0, 300.0 + k]), 10.0, rng, intrinsics=SMALL) for k in range(3)]
    with RgbdRecordingWriter(tmp_path / "rec", SMALL) as writer:
        for k, (color, depth) in enumerate(frames):
            writer.add(color, depth, 5.0 + 0.1 * k)
    with pytest.raises(DeviceError, match="already holds a recording"):
        RgbdRecordingWriter(tmp_path / "rec", SMALL)
    clock = ManualClock()
    recording = RgbdRecording(tmp_path / "rec", clock=clock, sleep=clock.sleep)
    recording.open()
    assert recording.intrinsics == SMALL and recording.times_s == pytest.approx([0.0, 0.1, 0.2])
    for color, depth in frames:
        frame = recording.read(timeout_s=1.0)
        np.testing.assert_array_equal(frame.color, color)
        np.testing.assert_array_equal(frame.depth, depth)
    with pytest.raises(EndOfRecordingError, match="end of RGB-D recording"):
        recording.read(timeout_s=1.0)

    (tmp_path / "rec" / "frames.csv").write_text("index,timestamp_s\n0,0.0\n1,x\n")
    with pytest.raises(DeviceError, match=r"frames.csv line 3: expected index,timestamp_s"):
        RgbdRecording(tmp_path / "rec").open()
    (tmp_path / "rec" / "frames.csv").write_text("index,timestamp_s\n0,0.0\n1,0.1\n2,0.2\n3,0.3\n")
    recording = RgbdRecording(tmp_path / "rec", clock=clock, sleep=clock.sleep)
    recording.open()
    for _ in range(3):
        recording.read(timeout_s=1.0)
    with pytest.raises(DeviceError, match=r"frame 3 is missing or unreadable"):
        recording.read(timeout_s=1.0)
    with pytest.raises(DeviceError, match=r"not found \(expected a folder\)"):
        RgbdRecording(tmp_path / "nowhere").open()


def test_edge_fitted_corners_beat_opencv_subpixel_corners(motion):
    """Against the exact projection of the marker's corners: the pose error of both refinements."""
    rng = np.random.default_rng(3)
    errors = {True: [], False: []}
    for t in (0.5, 3.0, 5.0, 9.5):
        position, rotation = motion.pose(t)
        image = aruco_frame(position, rotation, rng, marker_id=0)
        for refine in (True, False):
            detection = ArucoMarkerDetector("DICT_4X4_50", 0, edge_refinement=refine).detect(image)
            _, translation = aruco_pose(detection.corners_px, 30.0, INTRINSICS)
            errors[refine].append(np.linalg.norm(translation - position))
    assert max(errors[True]) < 0.5  # mm, at 300 mm
    assert np.mean(errors[True]) < 0.5 * np.mean(errors[False])
    # The exact corners give the exact pose: the reference the image-based figures are held to.
    corners = (rotation @ aruco_object_points(30.0).T).T + position
    pixels = (INTRINSICS.camera_matrix @ corners.T).T
    _, exact = aruco_pose(pixels[:, :2] / pixels[:, 2:], 30.0, INTRINSICS)
    np.testing.assert_allclose(exact, position, atol=1e-6)


def test_a_ball_is_located_at_its_centre_not_its_visible_surface():
    rng = np.random.default_rng(4)
    center = np.array([15.0, -10.0, 320.0])
    color, depth = ball_frames(center, 10.0, rng, intrinsics=SMALL)
    sphere = MarkerConfig(kind="color", ball_radius_mm=10.0).depth_tracker().locate(color, depth, SMALL)
    flat = MarkerConfig(kind="color").depth_tracker().locate(color, depth, SMALL)
    assert np.linalg.norm(sphere.position_mm - center) < 0.5  # 1 mm depth noise, 165 pixels
    assert np.linalg.norm(flat.position_mm - center) > 5.0  # the mean depth is the cap, in front


# ---------------------------------------------------------------------------------------
# The marker as configuration
# ---------------------------------------------------------------------------------------
def test_controller_file_round_trips_and_bad_files_name_the_problem(tmp_path):
    path = tmp_path / "controller.json"
    marker = MarkerConfig(dictionary="DICT_5X5_100", marker_id=7, length_mm=42.5, tip_offset_mm=(0, -60, 5))
    marker.to_json(path)
    assert MarkerConfig.from_json(path) == marker
    assert marker.describe() == "ArUco DICT_5X5_100 id 7, side 42.5 mm, tip offset (0, -60, 5) mm"
    ball = MarkerConfig(kind="color", hsv_low=(0, 100, 100), hsv_high=(10, 255, 255), ball_radius_mm=8)
    ball.to_json(path)
    assert MarkerConfig.from_json(path) == ball
    cases = {
        "[1, 2]": "not an 'mjx-peg controller' file",
        '{"format": "mjx-peg controller", "version": 9, "marker": {}}': "version 9",
        '{"format": "mjx-peg controller", "version": 1, "marker": {"size": 3}}': "unknown marker keys ['size']",
        '{"format": "mjx-peg controller", "version": 1, "marker": {"length_mm": "30"}}': "length_mm: must be",
        '{"format": "mjx-peg controller", "version": 1, "marker": {"length_mm": -1}}': "length_mm: must be",
        '{"format": "mjx-peg controller", "version": 1, "marker": {"dictionary": "DICT_X"}}': "'DICT_X' is not",
        '{"format": "mjx-peg controller", "version": 1, "marker": {"tip_offset_mm": 3}}': "must be a list",
        '{"format": "mjx-peg controller", "version": 1, "marker": {"id": 99}}': "99 is not in DICT_4X4_50",
        "{oops": "not readable JSON",
    }
    for text, message in cases.items():
        path.write_text(text)
        with pytest.raises(ValueError, match=re.escape(message)) as caught:
            MarkerConfig.from_json(path)
        assert str(path) in str(caught.value)


def test_the_printed_marker_is_the_marker_at_its_size(tmp_path, capsys):
    assert marker_main(["--out", str(tmp_path / "m.svg"), "--controller-out", str(tmp_path / "c.json")]) == 0
    assert "print" in capsys.readouterr().out
    root = ElementTree.parse(tmp_path / "m.svg").getroot()
    assert root.get("width") == "50mm"  # 30 mm of marker and 10 mm of white each side
    rects = [r for r in root.iter("{http://www.w3.org/2000/svg}rect") if r.get("x") is not None]
    cell = float(rects[0].get("width"))
    assert cell == pytest.approx(30.0 / 6)
    # Paint the cells back into an image: OpenCV finds the marker the controller file names.
    image = np.full((500, 500), 255, np.uint8)
    for rect in rects:
        x, y = (round(float(rect.get(k)) * 10) for k in ("x", "y"))
        image[y : y + int(cell * 10), x : x + int(cell * 10)] = 0
    detection = MarkerConfig.from_json(tmp_path / "c.json").detector().detect(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR))
    assert detection is not None and detection.marker_id == 0
    assert marker_main(["--out", str(tmp_path / "m.png")]) == 2
    assert marker_main(["--out", str(tmp_path / "m.svg"), "--dictionary", "DICT_NOPE"]) == 2


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--device", "webcam", "--marker", "color"], "--device webcam tracks an ArUco marker"),
        (["--device", "webcam", "--controller", "{tmp}/none.json"], "controller file {tmp}/none.json not found"),
        (["--device", "webcam", "--camera", "{tmp}/none.mp4"], "video {tmp}/none.mp4 not found"),
        (["--device", "handheld", "--camera", "{tmp}/none"], "the handheld plays a recorded RGB-D folder"),
        (["--device", "scripted", "--loop"], "not for --device scripted"),
    ],
)
def test_camera_arguments_are_checked(argv, message, tmp_path, capsys):
    from mjx_peg.cli import main

    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    log = tmp_path / "log.jsonl"
    assert main(["teleop", "--mode", "manual", *argv, "--headless", "--log", str(log)]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("mjx-peg teleop:")]
    assert len(err) == 1 and message.replace("{tmp}", str(tmp_path)) in err[0], err
    assert not log.exists()  # no session ran: no log is left behind


def test_a_lost_camera_is_named_as_such_not_as_a_lost_marker(marker_frames):
    from teleop.autonomy import sample_fault
    from teleop.config import AutonomyConfig
    from teleop.devices.handheld import CallableFrameSource
    from teleop.devices.webcam import WebcamController

    frames = iter(marker_frames[:3])

    def read_images():
        frame = next(frames, None)
        if frame is None:
            raise OSError("USB cable unplugged")
        return frame, None

    source = CallableFrameSource(read_images, INTRINSICS, name="camera 0")
    controller = WebcamController(source, MarkerConfig(marker_id=0).pose_tracker())
    for _ in range(3):
        controller.process_frame(source.read(timeout_s=0.1))
    assert controller.latest().fault is None and controller.latest().position_mm is not None
    with pytest.raises(DeviceError) as caught:
        source.read(timeout_s=0.1)
    controller.lose_camera(str(caught.value))  # what the reader thread does on a failed read
    sample = controller.latest()
    assert sample.position_mm is None
    assert sample.fault == "camera lost: camera 0 failed: USB cable unplugged"
    assert sample_fault(AutonomyConfig(), sample, sample.timestamp_s) == sample.fault
    assert controller.faults() == [sample.fault]


def test_the_shipped_demo_clip_and_controller_file_fit_together():
    """The README's no-camera command: its clip opens at its intrinsics, and the marker in it is found."""
    root = os.path.join(os.path.dirname(__file__), "..", "docs", "marker")
    marker = MarkerConfig.from_json(os.path.join(root, "controller.json"))
    intrinsics = CameraIntrinsics.from_json(os.path.join(root, "demo-intrinsics.json"))
    clip = VideoClip(os.path.join(root, "demo.mp4"), intrinsics)
    clip.open()
    try:
        assert clip.fps == pytest.approx(30.0) and clip.frame_count == 300
        frame = clip.read(timeout_s=1.0)
        assert marker.pose_tracker().locate(frame.color, intrinsics) is not None
    finally:
        clip.close()
