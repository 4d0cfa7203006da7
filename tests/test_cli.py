"""The `mjx-peg` command as a user meets it: complete help, one-line errors, the README's main command."""

from __future__ import annotations

import json
import os
import pathlib
import re
import subprocess
import sys

import pytest

from mjx_peg.cli import main, subcommands

ROOT = pathlib.Path(__file__).resolve().parents[1]

COMMANDS = [
    [],
    ["train"],
    ["eval"],
    ["bench"],
    ["bench", "env"],
    ["bench", "train"],
    ["bench", "memory"],
    ["bench", "gym"],
    ["bench", "learner"],
    ["bench", "runtime"],
    ["scene"],
    ["teleop"],
    ["teleop", "calibrate"],
    ["teleop", "marker"],
    ["study"],
    ["study", "run"],
    ["study", "simulate"],
    ["study", "report"],
]


def _run(
    argv: list[str], cwd: pathlib.Path = ROOT, timeout: float = 120, columns: int = 80
) -> subprocess.CompletedProcess:
    env = {**os.environ, "COLUMNS": str(columns), "JAX_PLATFORMS": "cpu"}
    command = [sys.executable, "-m", "mjx_peg.cli", *argv]
    return subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def test_the_top_level_help_names_every_subcommand_and_every_study_command():
    result = _run(["--help"])
    assert result.returncode == 0, result.stderr
    for name in subcommands():
        assert re.search(rf"^\s+{name}\s", result.stdout, re.M), name
    assert "study run" in result.stdout and "study simulate" in result.stdout and "study report" in result.stdout


@pytest.mark.parametrize("argv", COMMANDS, ids=lambda argv: " ".join(argv) or "mjx-peg")
def test_every_help_exits_0_and_fits_80_columns(argv):
    result = _run([*argv, "--help"])
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert len(lines) >= 3, result.stdout
    wide = [line for line in lines if len(line) > 80]
    assert not wide, wide


def test_the_train_help_wraps_each_option_as_one_paragraph():
    """A field's docstring wrapped over several source lines is one paragraph in `--help`,
    not also broken where the source broke it (each phrase below spans such a break)."""
    lines = _run(["train", "--help"]).stdout.splitlines()
    for phrase in ("new runs/<preset>", "`learning_rate` over `total_gradient_steps`", "cut at an episode's end"):
        assert any(phrase in line for line in lines), phrase


def test_a_reader_that_leaves_early_gets_no_error_line():
    """`mjx-peg train --help | head`: the pipe closes before the help is written; nothing on stderr."""
    env = {**os.environ, "COLUMNS": "80", "JAX_PLATFORMS": "cpu"}
    command = [sys.executable, "-m", "mjx_peg.cli", "train", "--help"]
    process = subprocess.Popen(command, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    process.stdout.close()  # the reader is gone before the first write
    stderr = process.stderr.read().decode()
    assert process.wait(timeout=120) == 141 and stderr == "", stderr


@pytest.mark.parametrize("argv", COMMANDS[1:], ids=lambda argv: " ".join(argv))
def test_an_unknown_flag_is_one_line_naming_the_command_exit_2(argv, capsys):
    assert main([*argv, "--no-such-flag"]) == 2
    captured = capsys.readouterr()
    err = [line for line in captured.err.splitlines() if line.strip()]
    assert len(err) == 1, err
    assert err[0].startswith(f"mjx-peg {argv[0]}: ") and "--help" in err[0], err[0]


def test_eval_of_a_run_folder_grades_its_best_policy_and_says_so(tmp_path, capsys):
    from train.checkpoint import policy_folder

    run = tmp_path / "run"
    for name in ("policy", "best_policy"):
        (run / name).mkdir(parents=True)
        (run / name / "policy.json").write_text("{}")
    assert policy_folder(run) == run / "best_policy"
    (run / "best_policy" / "policy.json").unlink()
    assert policy_folder(run) == run / "policy"
    assert policy_folder(run / "policy") == run / "policy"
    shipped = ROOT / "checkpoints" / "ddqn-cpu"
    assert main(["eval", str(shipped), "--episodes", "6"]) == 0
    out = capsys.readouterr().out
    epoch = json.loads((shipped / "policy" / "policy.json").read_text())["metadata"]["epoch"]
    assert out.startswith(f"policy: {shipped / 'policy'}\n  epoch {epoch}, ")
    assert "greedy policy: compiling and running 6 episodes ... " in out
    assert re.search(r"greedy policy success rate: \d+\.\d% \(6 episodes\)", out)


def test_the_readme_main_command_trains_its_first_epochs_in_a_new_run_folder(tmp_path):
    """`mjx-peg train --preset cpu` as the README gives it, stopped after 2 epochs by its own flag."""
    readme = (ROOT / "README.md").read_text()
    main_command = re.search(r"^pip install -e \. && (mjx-peg train [^\n#]*?)\s*(#|$)", readme, re.M)
    assert main_command, "the README's first command"
    argv = main_command.group(1).split()[1:]
    assert argv == ["train", "--preset", "cpu"]
    result = _run([*argv, "--stop-after-epochs", "2"], cwd=tmp_path, timeout=1200)
    assert result.returncode == 0, result.stderr[-3000:]
    (run,) = (tmp_path / "runs").iterdir()
    assert re.fullmatch(r"cpu-\d{8}-\d{6}", run.name)
    out = result.stdout
    from train.config import PRESETS

    num_envs = PRESETS["cpu"].num_envs
    assert f"mjx-peg train: run folder runs/{run.name}\n{num_envs} envs on 1 cpu device(s)" in out
    assert "compiling the training programs" in out and "compiled in" in out
    assert f"run runs/{run.name}: 2 epochs" in out
    assert re.search(r"random policy success rate: \d+\.\d% \(256 episodes\)", out)
    assert re.search(r"greedy policy success rate: \d+\.\d% \(256 episodes\)", out)
    assert f"best policy: runs/{run.name}/best_policy (epoch 2" in out
    # The exported best policy graded again, on the random policy's episodes.
    best = re.search(r"best policy on 256 fresh episodes: (\d+\.\d)% \(by position [\d.%, ]+\)\n", out)
    assert best and re.search(r"\nrandom policy on the same episodes: \d+\.\d%\n", out)
    wide = [line for line in out.splitlines() if len(line) > 80]
    assert not wide, wide
    assert (run / "policy" / "policy.json").is_file() and (run / "checkpoints").is_dir()


def test_each_run_gets_a_new_folder_and_resume_needs_one(tmp_path, capsys):
    from train.run_dir import new_run_dir

    first = new_run_dir("cpu", tmp_path)
    first.mkdir()
    second = new_run_dir("cpu", tmp_path)  # the same second: a suffix
    assert second != first and second.name.startswith(first.name) and not second.exists()
    assert main(["train", "--resume"]) == 2
    assert capsys.readouterr().err.strip() == "mjx-peg train: --resume: needs --run-dir, the run to continue"
