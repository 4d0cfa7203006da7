"""`mjx-peg bench learner`: one epoch's gradient steps timed per network variant."""

import dataclasses
import json

import pytest

from benchmarks.learner import time_learner
from mjx_peg import cli
from train.config import PRESETS
from train.networks import forward_flops


def test_tiny_preset_times_each_variant(tmp_path, capsys):
    path = tmp_path / "learner.json"
    argv = ["bench", "learner", "--preset", "tiny", "--dtypes", "float32", "bfloat16", "--conv-impls", "space_to_depth"]
    assert cli.main([*argv, "--repeats", "2", "--json-out", str(path)]) == 0
    report = json.loads(path.read_text())
    config = PRESETS["tiny"]
    assert report["benchmark"] == "learner" and report["device"].startswith("cpu")
    assert [(r["dtype"], r["conv_impl"]) for r in report["results"]] == [
        ("float32", "space_to_depth"),
        ("bfloat16", "space_to_depth"),
    ]
    flops = 5 * config.batch_size * forward_flops(config.network, 64, 4, 27)
    for result in report["results"]:
        assert result["gradient_steps"] == config.updates_per_epoch and result["batch_size"] == config.batch_size
        assert len(result["round_seconds"]) == 2 and all(s > 0 for s in result["round_seconds"])
        step_s = result["ms_per_gradient_step"] / 1e3
        steps = config.updates_per_epoch
        assert min(result["round_seconds"]) / steps <= step_s <= max(result["round_seconds"]) / steps
        assert result["gflop_per_gradient_step"] == pytest.approx(flops / 1e9)
        assert result["learner_bound_env_steps_per_s"] == pytest.approx(1 / step_s / config.replay_ratio)
        assert result["loss_finite"]
    out = capsys.readouterr().out
    assert "bfloat16 space_to_depth:" in out and "ms per gradient step" in out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--preset", "nope"], "unknown preset"),
        (["--preset", "tiny", "--repeats", "0"], "--repeats"),
        (["--preset", "tiny", "--dtypes", "float16"], "dtype: 'float16'"),
        (["--preset", "tiny", "--batch-size", "0"], "batch_size"),
    ],
)
def test_bad_arguments_exit_2(argv, message, capsys):
    assert cli.main(["bench", "learner", *argv]) == 2
    assert message in capsys.readouterr().err


def test_a_preset_with_the_auxiliary_loss_is_timed_with_its_head():
    """The `cpu` preset trains an auxiliary head: the timed gradient steps include it."""

    config = dataclasses.replace(PRESETS["tiny"], aux_weight=1.0)
    result = time_learner(config, repeats=1)
    assert result["loss_finite"] and result["ms_per_gradient_step"] > 0
