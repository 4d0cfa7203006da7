"""`mjx-peg bench env`: a tiny run writes every renderer' figures; bad input exits 2."""

import ast
import json
import os
import pathlib
import sys

import pytest

from benchmarks import cli as bench_cli
from benchmarks import env as bench_env
from mjx_peg import cli
from train.config import PRESETS


def test_bench_env_writes_every_renderer(tmp_path, capsys):
    path = tmp_path / "out" / "bench.json"
    status = bench_cli.main(["env", "--num-envs", "2", "--steps", "2", "--json", str(path)])
    assert status == 0
    report = json.loads(path.read_text())
    assert report["backend"] and report["device_kind"]
    results = {r["renderer"]: r for r in report["results"]}
    assert set(results) == set(bench_env.RENDERERS)
    for r in results.values():
        assert r["num_envs"] == 2 and r["steps"] == 2
        assert r["steps_per_s"] > 0 and r["seconds"] > 0 and r["compile_s"] > 0
        assert r["render_only"]["frames_per_s"] > 0
    assert 0.5 < report["agreement"]["geom_id_fraction"] <= 1.0
    # The kernel, interpreted on the CPU, draws the pure-JAX renderer's frames; XLA cannot cost it.
    assert report["kernel_parity"]["frames_equal"] == 1.0 and report["kernel_parity"]["frames"] == 2
    assert results[bench_env.KERNEL]["render_only"]["roofline"] is None
    assert results[bench_env.OURS]["render_only"]["roofline"]["fraction"] > 0
    table = capsys.readouterr().out
    assert bench_env.OURS in table and bench_env.BASELINE in table


def test_bench_env_times_the_kinematic_instrument(tmp_path):
    path = tmp_path / "bench.json"
    argv = ["env", "--num-envs", "2", "--steps", "2", "--renderers", "pure-jax", "--instrument", "kinematic"]
    assert bench_cli.main([*argv, "--json", str(path)]) == 0
    report = json.loads(path.read_text())
    assert report["env"]["instrument"] == "kinematic"
    assert [r["renderer"] for r in report["results"]] == [bench_env.OURS] and report["results"][0]["steps_per_s"] > 0


@pytest.mark.parametrize(
    "argv",
    [
        ["bench", "env", "--steps", "0"],
        ["bench", "env", "--num-envs", "0"],
        ["bench", "env", "--num-envs", "two"],
        ["bench", "env", "--bogus"],
        ["bench", "env", "--instrument", "teleport"],
        ["bench", "train", "--preset", "nope"],
        ["bench", "train", "--kernel", "cuda"],
        ["bench", "train", "--config.env.render.kernel", "cuda"],
        ["bench", "train", "--config.num-envs", "0"],
        ["bench", "nope"],
        ["bench"],
    ],
)
def test_bad_arguments_exit_2(argv, capsys):
    assert cli.main(argv) == 2
    assert "mjx-peg bench" in capsys.readouterr().err


def test_bad_argument_raises_usage_error():
    with pytest.raises(cli.UsageError):
        bench_cli.main(["env", "--steps", "-1"])


def test_unknown_renderer_exits_2(capsys):
    assert cli.main(["bench", "env", "--renderers", "pure-jax", "opengl"]) == 2
    assert "opengl" in capsys.readouterr().err


def test_bench_train_reports_the_time_to_its_target(tmp_path, capsys):
    path = tmp_path / "train.json"
    argv = ["bench", "train", "--preset", "tiny", "--target-success", "0", "--seed", "3"]
    argv += ["--config.learning-starts", "8"]
    assert cli.main([*argv, "--run-dir", str(tmp_path), "--json-out", str(path)]) == 0
    report = json.loads(path.read_text())
    evals = [json.loads(line) for line in (tmp_path / "run" / "eval.jsonl").read_text().splitlines()]
    run_config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert report["seed"] == 3 and run_config["seed"] == 3 and run_config["learning_starts"] == 8
    # What the run changed of its preset, the target aside (the shortcut --seed among them).
    assert report["config_overrides"] == {"seed": 3, "learning_starts": 8}
    assert report["host"]["cores"] == os.cpu_count() and report["host"]["cpu"]
    # A target of 0 is reached by the first evaluation, and it stops the run there: if it waited
    # for its program to compile, the checkpoint of the same epoch waited for it in turn.
    assert report["seconds_to_target"] == evals[0]["wall_seconds"]
    assert report["env_steps_to_target"] == evals[0]["env_steps"] == 2 * PRESETS["tiny"].steps_per_epoch
    assert len(evals) == 1 and report["deferred_evaluations"] in (0, 1)
    assert report["env_steps"] == evals[-1]["env_steps"]
    assert 0 < report["seconds_to_target"] <= report["wall_seconds"]
    # The first epoch ended before the evaluation after the second; that evaluation took the
    # seconds between when training reached it and when its results were on the host.
    assert 0 < report["first_epoch_seconds"] < report["seconds_to_target"]
    assert report["evaluations_to_target"] == 1
    assert report["evaluation_seconds_to_target"] == evals[0]["wall_seconds"] - evals[0]["due_seconds"] > 0
    assert 0.0 <= report["random_success"] <= 1.0 and report["env_steps_per_s_env_only"] > 0
    assert {"lower", "init", "collect", "learn"} <= set(report["compile_seconds"])
    # The start's timeline: in order, each program traced, then compiled for at least the
    # seconds compile_seconds gives (it may wait for a free worker in between); training started
    # once init, collect and idle compiled.
    timeline = report["timeline"]
    assert list(timeline.values()) == sorted(timeline.values()) and next(iter(timeline)) == "trainer"
    for name in ("init", "collect", "learn", "idle", f"evaluate-{PRESETS['tiny'].eval_envs}"):
        compiled = timeline[f"{name} compiled"] - timeline[f"{name} traced"]
        assert compiled >= report["compile_seconds"][name] - 0.02, name
    assert max(timeline[f"{name} compiled"] for name in ("init", "collect", "idle")) <= timeline["ready"]
    assert timeline[f"evaluate-{PRESETS['tiny'].eval_envs} traced"] > timeline["idle traced"]  # last on a CPU
    assert timeline["ready"] < timeline["first epoch"] == pytest.approx(report["first_epoch_seconds"], abs=0.01)
    assert "seconds_to_target" in capsys.readouterr().out


def test_the_library_never_imports_the_benchmarks():
    root = pathlib.Path(__file__).resolve().parents[1]
    for package in ("mjx_peg", "train", "teleop"):
        for path in sorted((root / package).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import):
                    modules = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom):
                    modules = [node.module or ""]
                else:
                    continue
                assert not any(m == "benchmarks" or m.startswith("benchmarks.") for m in modules), path


def test_bench_gym_without_the_gym_extra_is_one_line_naming_it(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # as after `pip install -e .` alone
    assert cli.main(["bench", "gym", "--learners", "sb3"]) == 2
    (err,) = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert err == 'mjx-peg bench: needs stable_baselines3: pip install -e ".[gym]" (the gym extra)'


def test_bench_help_lists_every_benchmark(capsys):
    assert bench_cli.main(["--help"]) == 0
    listed = capsys.readouterr().out
    assert set(bench_cli.BENCHMARKS) == {"env", "train", "memory", "gym", "learner", "runtime"}
    for name in bench_cli.BENCHMARKS:
        assert f"\n  {name} " in listed, name
