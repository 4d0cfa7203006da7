"""`mjx-peg bench memory`: XLA's byte counts, the predictions they give, and their check."""

import json

import pytest

from mjx_peg import cli
from train.config import PRESETS
from train.replay import FrameReplay


def test_tiny_preset_predictions_are_checked_by_running_them(tmp_path, capsys):
    path = tmp_path / "memory.json"
    argv = ["bench", "memory", "--preset", "tiny", "--probe-envs", "2", "4", "--memory-gb", "0.02", "--verify"]
    assert cli.main([*argv, "--json-out", str(path)]) == 0
    report = json.loads(path.read_text())
    line, epoch = report["env_step"], report["epoch"]
    assert report["available_bytes"] == int(0.02 * 2**30) and report["available_source"] == "--memory-gb"
    # A step holds at least its state; the peak grows with N.
    assert line["peak_bytes_per_env"] >= line["state_bytes_per_env"] > 4 * 64 * 64  # 4 stacked frames
    assert line["probe_peak_bytes"][1] > line["probe_peak_bytes"][0]
    # The largest N is a multiple of the smaller probe, and one more probe's worth would not fit.
    largest = report["largest_num_envs"]
    assert largest > 0 and largest % 2 == 0
    assert line["fixed_bytes"] + (largest + 2) * line["peak_bytes_per_env"] > report["available_bytes"]
    # Replay bytes: the formula agrees with the arrays the trainer allocates.
    config = PRESETS["tiny"]
    assert epoch["bytes_per_transition"] == 64 * 64 + 14
    assert epoch["replay_bytes"] == epoch["buffer_size"] * epoch["bytes_per_transition"] + 8  # + write index, count
    replay = FrameReplay(config.buffer_size, config.num_envs, (64, 64), 4)
    assert epoch["buffer_size"] == replay.steps_per_env * config.num_envs
    assert report["largest_buffer_size"] % config.num_envs == 0
    assert report["verify_env"] == {"num_envs": largest, "ran": True, "peak_bytes_in_use": None}  # CPU: no stats
    assert report["verify_buffer"]["ran"] and report["verify_buffer"]["buffer_size"] == report["largest_buffer_size"]
    out = capsys.readouterr().out
    assert f"largest N that fits: {largest:,}" in out and "verified" in out


@pytest.mark.parametrize(
    "argv",
    [
        ["--preset", "nope"],
        ["--probe-envs", "8", "4"],
        ["--memory-gb", "-1"],
    ],
)
def test_bad_arguments_exit_2(argv, capsys):
    assert cli.main(["bench", "memory", *argv]) == 2
    assert "mjx-peg bench" in capsys.readouterr().err
