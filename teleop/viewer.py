"""The interactive window: `mujoco.viewer`'s passive viewer on a session, paced to real time.

Kept thin on purpose (it needs a display, so it is not tested here): everything it shows
comes from `teleop.video.status_text` and `teleop.video.add_markers`, which the headless video
uses too. The mode (AUTO / MANUAL / HOLD / CLUTCH) and the target are drawn over the scene.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

from teleop.video import add_markers, status_text


def run_viewer(
    session,
    key_callback: Callable[[int], None] | None = None,
    overlays: Sequence[Callable] = (),
    instructions: str | None = None,
):
    """Runs the session's current trial in a viewer window until it ends or the window closes.

    Args:
        session: a `teleop.runtime.Session` with a trial started.
        key_callback: receives GLFW key codes (key-down only), e.g. a keyboard device's `on_key`.
        overlays: more drawings into the viewer's `user_scn`, each called as `overlay(scene,
            session)` (e.g. `teleop.study.feedback.GraspPoseOverlay`; its `text(session)`, if it
            has one, is shown at the bottom left).
        instructions: a line shown at the top right (e.g. the study's leg).

    Returns:
        The trial's result (a failed "stopped" one if the window was closed first).
    """
    import mujoco
    import mujoco.viewer

    with mujoco.viewer.launch_passive(session.model, session.data, key_callback=key_callback) as viewer:
        wall_start, sim_start = time.perf_counter(), session.time_s
        while viewer.is_running() and not session.trial_done:
            with viewer.lock():
                info = session.step()
                title, details = status_text(session, info)
                texts = [(None, mujoco.mjtGridPos.mjGRID_TOPLEFT, title, details)]
                if instructions:
                    texts.append((None, mujoco.mjtGridPos.mjGRID_TOPRIGHT, "study", instructions))
                lines = [t for t in (getattr(o, "text", lambda _: "")(session) for o in overlays) if t]
                if lines:
                    texts.append((None, mujoco.mjtGridPos.mjGRID_BOTTOMLEFT, "feedback", "\n".join(lines)))
                viewer.set_texts(texts)
                viewer.user_scn.ngeom = 0
                add_markers(viewer.user_scn, session)
                for overlay in overlays:
                    overlay(viewer.user_scn, session)
            viewer.sync()
            ahead = (session.time_s - sim_start) - (time.perf_counter() - wall_start)
            if ahead > 0:
                time.sleep(ahead)
    return session.stop_trial()
