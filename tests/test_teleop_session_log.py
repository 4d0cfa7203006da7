"""The session log: M and T from a hand-made log, flushing, a kill loses at most a second."""

import json
import os
import signal
import subprocess
import sys
import textwrap

import pytest

from teleop.session_log import (
    SessionLog,
    controller_travel_mm,
    override_latencies,
    read_log,
    summarize,
    trial_metrics,
)

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def tick(trial, t, position, mode="MANUAL", events=(), raw=0.0):
    controller = None if position is None else {"t": t, "position_mm": list(position), "clutch": False, "grip": 0.0}
    return {
        "type": "tick",
        "trial": trial,
        "t": t,
        "mode": mode,
        "controller": controller,
        "events": list(events),
        "raw_override_mm": raw,
    }


def hand_made_log():
    """Two trials: a 3-4-5 path with a dropout (success at 7.5 s), then a failed one."""
    return [
        {"type": "header", "format": 1},
        {"type": "trial_start", "trial": 0, "t": 2.0, "source": 1, "target": 2, "mode": "semi"},
        tick(0, 2.0, [0, 0, 0], mode="AUTO"),
        tick(0, 2.5, [0, 0, 0], mode="AUTO"),
        tick(0, 3.0, [3, 0, 0], events=["override"]),
        tick(0, 3.5, None, mode="HOLD", events=["fault: marker lost"]),
        tick(0, 4.0, [3, 4, 0], events=["recovered"]),
        tick(0, 4.5, [3, 4, 12]),
        {"type": "trial_end", "trial": 0, "t": 7.5, "success": True, "reason": "complete"},
        {"type": "trial_start", "trial": 1, "t": 10.0, "source": None, "target": 3, "mode": "manual"},
        tick(1, 10.0, [3, 4, 12]),
        tick(1, 11.0, [3, 4, 2]),
        {"type": "trial_end", "trial": 1, "t": 12.0, "success": False, "reason": "time limit"},
    ]


def test_metrics_of_a_hand_made_log():
    records = hand_made_log()
    first, second = trial_metrics(records)
    assert (first.success, first.T_s, first.M_mm, first.mode) == (True, 5.5, 3 + 4 + 12, "semi")
    assert (second.success, second.T_s, second.M_mm, second.duration_s) == (False, None, 10.0, 2.0)
    assert second.source is None and second.target == 3
    # The whole session's travel, and the jitter deadband.
    assert controller_travel_mm(records) == 29.0
    assert controller_travel_mm(records, min_step_mm=5.0) == 12.0 + 10.0 + 5.0  # 3, 4 merge into one 5 mm step
    summary = summarize([first, second])
    assert summary["semi"] == {"trials": 1, "success_rate": 1.0, "M_mm": 19.0, "T_s": 5.5}
    assert summary["manual"]["success_rate"] == 0.0


def test_override_latency_from_the_log():
    records = [
        tick(0, 0.00, [0, 0, 0], mode="AUTO", raw=0.0),
        tick(0, 0.02, [1, 0, 0], mode="AUTO", raw=1.0),  # onset
        tick(0, 0.04, [6, 0, 0], mode="AUTO", raw=6.0),  # crosses 5 mm
        tick(0, 0.06, [9, 0, 0], mode="AUTO", raw=9.0),
        tick(0, 0.08, [12, 0, 0], mode="MANUAL", raw=12.0, events=["override"]),
    ]
    (latency,) = override_latencies(records, threshold_mm=5.0)
    assert latency["ticks_after_crossing"] == 2
    assert latency["after_crossing_s"] == pytest.approx(0.04)
    assert latency["after_onset_s"] == pytest.approx(0.06)


def test_writer_flushes_every_second_of_session_time(tmp_path):
    path = tmp_path / "log.jsonl"
    log = SessionLog(path, flush_s=1.0)
    log.write({"type": "header", "format": 1})
    assert read_log(path) == [{"type": "header", "format": 1}]  # non-tick records are flushed at once
    for k in range(251):  # 5 s at 50 Hz
        log.write(tick(0, k * 0.02, [k, 0, 0]))
        if k * 0.02 >= 1.0:
            on_disk = [r for r in read_log(path) if r["type"] == "tick"]
            assert on_disk and k * 0.02 - on_disk[-1]["t"] < 1.0 + 1e-9
    log.close()
    assert len(read_log(path)) == 252


def test_read_log_skips_a_truncated_last_line_and_names_bad_files(tmp_path):
    path = tmp_path / "log.jsonl"
    path.write_text(json.dumps({"type": "header"}) + "\n" + '{"type": "tick", "t": 0.')
    assert read_log(path) == [{"type": "header"}]
    path.write_text('{"type": \n' + json.dumps({"type": "header"}) + "\n")
    with pytest.raises(ValueError, match="line 1"):
        read_log(path)
    with pytest.raises(FileNotFoundError, match="no such file"):
        read_log(tmp_path / "missing.jsonl")


WRITER = textwrap.dedent(
    """
    import sys, time
    from teleop.session_log import SessionLog

    log = SessionLog(sys.argv[1], flush_s=1.0)
    log.write({"type": "header", "format": 1})
    for k in range(400):  # 8 s of session time at 50 Hz, written quickly
        log.write({"type": "tick", "trial": 0, "t": k * 0.02, "controller": None, "events": []})
    print("written", flush=True)
    time.sleep(60)
    """
)


def test_a_killed_session_loses_at_most_its_last_second(tmp_path):
    path = tmp_path / "log.jsonl"
    child = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], cwd=REPO, stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "written"
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
    ticks = [r for r in read_log(path) if r["type"] == "tick"]
    assert ticks and 399 * 0.02 - ticks[-1]["t"] <= 1.0 + 1e-9, ticks[-1]
