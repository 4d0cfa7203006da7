"""Headless video of a session (MuJoCo's offscreen renderer, EGL), and the overlay both displays share.

`status_text` says what the video shows: the mode (AUTO / MANUAL / HOLD /
CLUTCH), why a HOLD holds, d and the angle error, the target. `add_markers` draws the target
peg and the current grasp point into a `mujoco.MjvScene` (the window's scene, or the
offscreen renderer's scene). `VideoRecorder` is a session hook that writes frames to an .mp4
at a fixed frame rate of session time.
"""

from __future__ import annotations

import os
import pathlib
from collections.abc import Callable, Sequence

import cv2
import mujoco
import numpy as np

from mjx_peg.dimensions import MM

_MODE_COLOURS = {"AUTO": (60, 200, 60), "MANUAL": (40, 140, 255), "HOLD": (40, 40, 230), "CLUTCH": (0, 200, 230)}


def status_text(session, info) -> tuple[str, str]:
    """(title, details) of a tick: the mode and why it holds; d, angle, target and time."""
    mode = str(info.mode)
    title = mode if info.hold_reason is None else f"{mode} ({info.hold_reason})"
    trial = session.trial
    target = "" if trial is None else f"target: position {trial.target_position}"
    details = f"d {info.d_mm:5.1f} mm  angle {info.angle_deg:4.1f} deg  {target}  t {info.t_s:6.2f} s"
    return title, details


def _add_geom(scene: mujoco.MjvScene, kind: int, size, pos, rgba) -> None:
    if scene.ngeom >= scene.maxgeom:
        return
    mujoco.mjv_initGeom(
        scene.geoms[scene.ngeom],
        kind,
        np.asarray(size, float),
        np.asarray(pos, float),
        np.eye(3).ravel(),
        np.asarray(rgba, np.float32),
    )
    scene.ngeom += 1


def add_markers(scene: mujoco.MjvScene, session) -> None:
    """Adds the target peg's marker (a translucent disc) and the grasp point (a small sphere) to `scene`."""
    g = session.geometry
    target = session.target_mm
    if target is not None:
        _add_geom(
            scene,
            mujoco.mjtGeom.mjGEOM_CYLINDER,
            [0.009, 0.0005, 0.0],
            [target[0] * MM, target[1] * MM, g.board_top + 0.0006],
            [0.1, 0.9, 1.0, 0.5],
        )
    ring_pos = session.data.xpos[g.ring_body]
    ring_mat = session.data.xmat[g.ring_body].reshape(3, 3)
    midpoints = ring_pos + g.wall_midpoints @ ring_mat.T
    tip = session.data.site_xpos[g.tip_site]
    nearest = midpoints[np.argmin(np.linalg.norm(midpoints[:, :2] - tip[:2], axis=-1))]
    _add_geom(
        scene,
        mujoco.mjtGeom.mjGEOM_SPHERE,
        [0.0012, 0, 0],
        nearest + np.array([0.0, 0.0, 0.5 * g.wall_height]),
        [1, 0.2, 0.2, 0.8],
    )


class VideoRecorder:
    """A session hook that records the scene to an .mp4 (without a display it renders through EGL:
    `mjx_peg.gl_backend`).

    Args:
        model: the session's model.
        path: the output file (.mp4, written with OpenCV's "mp4v" codec).
        fps: frames per second of session time.
        width, height: frame size (at most the model's offscreen buffer, 640x480 here).
        camera: a camera name; None: a free camera looking at the board from the front.
        overlays: more drawings, each called as `overlay(scene, session)` after the markers
            (e.g. `teleop.study.feedback.GraspPoseOverlay`); one with a `text(session)` method
            also gets its line of text drawn under the title.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        path: str | pathlib.Path,
        fps: float = 25.0,
        width: int = 640,
        height: int = 480,
        camera: str | None = None,
        overlays: Sequence[Callable] = (),
    ):
        if fps <= 0:
            raise ValueError("fps: must be positive")
        self.path = pathlib.Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fps = fps
        self.overlays = list(overlays)
        try:
            self._renderer = mujoco.Renderer(model, height, width)
        except Exception as error:  # no GL context, or a frame too large
            backend = os.environ.get("MUJOCO_GL") or "glfw"
            reason = (str(error).splitlines() or [type(error).__name__])[0]
            raise RuntimeError(
                f"video {self.path}: MuJoCo's offscreen renderer failed with MUJOCO_GL={backend} ({reason}); "
                "without a display, import mjx_peg before mujoco (it chooses EGL or OSMesa) or set MUJOCO_GL=egl, "
                "with libegl1 libegl-mesa0 installed"
            ) from None
        if camera is None:
            self._camera = mujoco.MjvCamera()
            self._camera.lookat[:] = [0.01, 0.0, 0.01]
            self._camera.distance = 0.22
            self._camera.azimuth = 180.0
            self._camera.elevation = -50.0
        else:
            self._camera = camera
        self._writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
        if not self._writer.isOpened():
            raise RuntimeError(f"video {self.path}: cannot open for writing")
        self._next_t = 0.0
        self.frames = 0

    def __call__(self, session, info) -> None:
        """Writes a frame if the session's time has reached the next frame's time."""
        if session.time_s + 1e-9 < self._next_t:
            return
        self._next_t = session.time_s + 1.0 / self.fps
        self._renderer.update_scene(session.data, self._camera)
        add_markers(self._renderer.scene, session)
        for overlay in self.overlays:
            overlay(self._renderer.scene, session)
        rgb = self._renderer.render()
        frame = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        title, details = status_text(session, info)
        colour = _MODE_COLOURS.get(str(info.mode), (255, 255, 255))
        cv2.putText(frame, title, (12, 34), cv2.FONT_HERSHEY_SIMPLEX, 1.0, colour, 2, cv2.LINE_AA)
        cv2.putText(frame, details, (12, frame.shape[0] - 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1)
        for k, text in enumerate(t for t in (getattr(o, "text", lambda _: "")(session) for o in self.overlays) if t):
            cv2.putText(frame, text, (12, 60 + 20 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (80, 255, 80), 1, cv2.LINE_AA)
        self._writer.write(frame)
        self.frames += 1

    def close(self) -> None:
        """Finishes the file; safe to call twice."""
        if self._writer is not None:
            self._writer.release()
            self._writer = None
            self._renderer.close()
