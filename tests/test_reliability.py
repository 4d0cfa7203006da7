"""Fault injection: two writers, interrupts, dead ends and bad paths, each as a user meets it.

Each test reproduces a way a careless or unlucky user broke a run or a session, on a small
scale, and asserts what they now get: one line naming the problem and the right exit status,
and nothing already saved lost.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import re
import signal
import subprocess
import sys
import time

import pytest

from mjx_peg.cli import main
from teleop.session_log import SessionLog, default_log_path
from train.run_dir import RunLock, check_memory, set_aside_incomplete_run


def _one_error_line(capsys, prefix: str) -> str:
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and err[0].startswith(prefix), err
    return err[0]


def _train(*argv: str) -> subprocess.Popen:
    command = [sys.executable, "-m", "mjx_peg.cli", "train", "--preset", "tiny", *argv]
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=os.environ.copy())


# ---------------------------------------------------------------------------------------
# Two writers
# ---------------------------------------------------------------------------------------
def test_a_second_training_process_on_a_run_folder_is_refused_naming_the_first(tmp_path, capsys):
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from train.run_dir import RunLock; lock = RunLock(sys.argv[1]); "
         "lock.acquire(); print('held', flush=True); time.sleep(60)", str(tmp_path / "run")],
        stdout=subprocess.PIPE, text=True, env=os.environ.copy(),
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        assert main(["train", "--preset", "tiny", "--run-dir", str(tmp_path / "run")]) == 2
        line = _one_error_line(capsys, "mjx-peg train: run dir")
        assert f"in use by process {holder.pid}" in line
    finally:
        holder.kill()  # kill -9: the kernel drops the lock with the process
        holder.wait()
    with RunLock(tmp_path / "run"):  # free again, no stale lock to clear by hand
        assert (tmp_path / "run" / ".lock").read_text().strip() == str(os.getpid())


def test_session_logs_are_never_overwritten(tmp_path, capsys):
    log = tmp_path / "session.jsonl"
    log.write_text('{"type": "header"}\n')
    with pytest.raises(FileExistsError, match=r"session log .*session.jsonl already exists"):
        SessionLog(log)
    assert log.read_text() == '{"type": "header"}\n'
    argv = ["teleop", "--device", "scripted", "--mode", "manual", "--headless"]
    assert main([*argv, "--log", str(log)]) == 2
    assert "already exists; choose another --log" in _one_error_line(capsys, "mjx-peg teleop:")
    assert main([*argv, "--device", "replay", "--replay-log", str(log), "--log", str(log)]) == 2
    assert "is the log being replayed" in _one_error_line(capsys, "mjx-peg teleop:")
    assert log.read_text() == '{"type": "header"}\n'
    # Two sessions started in the same second by two processes get two logs.
    names = subprocess.run(
        [sys.executable, "-c", "from teleop.session_log import default_log_path; print(default_log_path('x'))"],
        capture_output=True, text=True, check=True, env=os.environ.copy(),
    ).stdout.strip()  # fmt: skip
    assert names != str(default_log_path("x"))


# ---------------------------------------------------------------------------------------
# Dead ends and interrupts
# ---------------------------------------------------------------------------------------
def test_a_folder_without_a_complete_checkpoint_takes_a_fresh_run_and_keeps_the_old_files(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text("{}")  # a run killed before its first checkpoint completed
    (run / "episodes.csv").write_text("epoch,episode\n1,0\n")
    (run / "checkpoints").mkdir()
    assert main(["train", "--preset", "tiny", "--run-dir", str(run), "--resume"]) == 2
    assert "no complete checkpoint to resume from; run without --resume" in _one_error_line(capsys, "mjx-peg")
    previous = set_aside_incomplete_run(run)  # what a fresh run does first
    assert previous.name.startswith("previous-") and (previous / "episodes.csv").read_text() == "epoch,episode\n1,0\n"
    assert sorted(p.name for p in run.iterdir() if p.name != ".lock") == [previous.name]


def test_ctrl_c_in_training_saves_a_checkpoint_and_resume_goes_on(tmp_path):
    run = tmp_path / "run"
    run.mkdir()  # a run killed before its first checkpoint: the fresh run starts here anyway
    (run / "config.json").write_text("{}")
    (run / "checkpoints").mkdir()
    process = _train("--run-dir", str(run), "--config.total-env-steps", "100000", "--config.checkpoint-every", "1000")
    deadline = time.monotonic() + 600
    episodes = run / "episodes.csv"
    while time.monotonic() < deadline and process.poll() is None:
        if episodes.exists() and len(episodes.read_text().splitlines()) > 3:
            break  # the epoch loop is running
        time.sleep(0.2)
    process.send_signal(signal.SIGINT)
    out, err = process.communicate(timeout=120)
    assert process.returncode == 130, out + err
    assert "held a run with no complete checkpoint; its files are now in" in out
    (previous,) = run.glob("previous-*")
    assert (previous / "config.json").read_text() == "{}"
    lines = [line for line in err.splitlines() if line.startswith("mjx-peg train:")]
    assert len(lines) == 1 and "interrupted at epoch" in lines[0] and "--resume goes on" in lines[0], err
    assert "Traceback" not in err
    epoch = int(lines[0].split("interrupted at epoch ")[1].split(";")[0])
    assert f"the checkpoint of epoch {epoch}" in lines[0]
    from train.checkpoint import train_config_from_dict
    from train.run import run_training

    config = train_config_from_dict(json.loads((run / "config.json").read_text()))
    resumed = run_training(config, run, resume=True, progress=False, stop_after_epochs=epoch + 2)
    assert resumed.epochs == epoch + 2  # it went on from the interrupted epoch
    # --resume with an option that changes the run's config is refused, naming the field.
    done = subprocess.run(
        [sys.executable, "-m", "mjx_peg.cli", "train", "--run-dir", str(run), "--resume", "--preset", "tiny",
         "--config.learning-rate", "0.1"],
        capture_output=True, text=True, env=os.environ.copy(),
    )  # fmt: skip
    assert done.returncode == 2 and "learning_rate (0.0003 in the run, 0.1 asked)" in done.stderr, done.stderr
    assert json.loads((run / "config.json").read_text())["learning_rate"] == 0.0003


# ---------------------------------------------------------------------------------------
# Bad paths and sizes
# ---------------------------------------------------------------------------------------
def test_a_replay_larger_than_memory_is_refused_before_allocating(tmp_path, capsys):
    import jax

    with pytest.raises(MemoryError, match=r"buffer_size: the replay needs 931.32 GiB"):
        check_memory(10**12, jax.devices()[0])
    assert "GiB" in check_memory(10**6, jax.devices()[0])
    run = tmp_path / "run"
    assert main(["train", "--preset", "tiny", "--run-dir", str(run), "--config.buffer-size", "2000000000"]) == 2
    assert "lower --config.buffer-size" in _one_error_line(capsys, "mjx-peg train: buffer_size: the replay needs")
    assert not (run / "config.json").exists()  # nothing written for a run that cannot start


@pytest.mark.parametrize(
    "argv",
    [
        ["train", "--preset", "tiny", "--run-dir", "{file}/run"],  # a file where a folder is needed
        ["teleop", "--device", "scripted", "--mode", "manual", "--headless", "--log", "{file}/log.jsonl"],
        ["teleop", "--device", "scripted", "--mode", "manual", "--headless", "--log", "{tmp}"],  # a folder
    ],
)
def test_paths_that_cannot_be_written_are_one_line_naming_them(argv, tmp_path, capsys):
    (tmp_path / "a-file").write_text("")
    argv = [a.replace("{file}", str(tmp_path / "a-file")).replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(argv) == 2
    line = _one_error_line(capsys, f"mjx-peg {argv[0]}:")
    assert str(tmp_path) in line


def test_a_kill_after_a_checkpoint_loses_no_evaluation_due_before_it(tmp_path):
    """The first evaluation falls due while its program still compiles; kill -9 at the first checkpoint."""
    run = tmp_path / "run"
    process = _train(
        "--run-dir", str(run), "--config.total-env-steps", "100000", "--config.eval-every", "2",
        "--config.checkpoint-every", "4",
    )  # fmt: skip
    deadline = time.monotonic() + 600
    checkpoints = run / "checkpoints"
    while time.monotonic() < deadline and process.poll() is None:
        if checkpoints.is_dir() and any(p.name.isdigit() for p in checkpoints.iterdir()):
            break  # orbax renames a checkpoint into place once it is complete
        time.sleep(0.05)
    process.kill()
    process.communicate()
    saved = [int(p.name) for p in checkpoints.iterdir() if p.name.isdigit()]
    assert saved, "no checkpoint was written"
    evaluated = [json.loads(line)["epoch"] for line in (run / "eval.jsonl").read_text().splitlines()]
    assert set(range(2, max(saved) + 1, 2)) <= set(evaluated), (saved, evaluated)


def test_an_edited_config_json_is_refused_on_resume_before_compiling(tiny_run, tmp_path, capsys):
    """config.json changed after the run started (the network's width): one line naming it, in seconds."""
    import shutil

    run_dir, _ = tiny_run
    edited = tmp_path / "run"
    shutil.copytree(run_dir, edited)
    config = json.loads((edited / "config.json").read_text())
    config["network"]["hidden"] = config["network"]["hidden"] * 2
    (edited / "config.json").write_text(json.dumps(config))
    assert main(["train", "--run-dir", str(edited), "--resume"]) == 2
    captured = capsys.readouterr()
    (line,) = captured.err.strip().splitlines()
    assert line.startswith(f"mjx-peg train: checkpoint {edited / 'checkpoints'}")
    assert f"does not match {edited / 'config.json'}" in line and "edited after the run started" in line
    assert "compiled in" not in captured.out  # refused before compiling


def test_contacts_in_the_mjx_env_are_one_line_not_a_traceback(capsys):
    from mjx_peg.config import EnvConfig
    from mjx_peg.env import PegTransferEnv

    with pytest.raises(ValueError, match=r"^env.contacts: MJX cannot collide this scene's geoms"):
        PegTransferEnv(EnvConfig(contacts=True))


# ---------------------------------------------------------------------------------------
# Bad values for every config field
# ---------------------------------------------------------------------------------------
def _config_fields():
    from mjx_peg.config import EnvConfig, RenderConfig
    from teleop.config import AutonomyConfig, MappingConfig, SessionConfig, TrialConfig
    from train.config import NetworkConfig, TrainConfig

    configs = (RenderConfig, EnvConfig, NetworkConfig, TrainConfig, MappingConfig, AutonomyConfig, TrialConfig)
    for cls in (*configs, SessionConfig):
        for field in dataclasses.fields(cls):
            kind = str(field.type).removesuffix(" | None")
            if kind in ("bool", "int", "float"):
                yield pytest.param(cls, field.name, kind, id=f"{cls.__name__}.{field.name}")


@pytest.mark.parametrize("cls, name, kind", list(_config_fields()))
def test_every_config_field_refuses_values_of_the_wrong_kind(cls, name, kind):
    bad = {"bool": ["yes", 1, None], "int": ["8", 2.5, float("nan"), None, True], "float": ["0.1", float("nan"),
           float("inf"), None, False]}[kind]  # fmt: skip
    default = cls()
    for value in bad:
        if value is None and "None" in str(next(f.type for f in dataclasses.fields(cls) if f.name == name)):
            continue  # an optional field: None is its "unset"
        with pytest.raises(ValueError, match=rf"^{name}: "):
            dataclasses.replace(default, **{name: value})


def test_a_bad_config_value_on_the_command_line_is_one_line_exit_2(tmp_path, capsys):
    argv = ["train", "--preset", "tiny", "--run-dir", str(tmp_path / "r"), "--config.learning-rate", "nan"]
    assert main(argv) == 2
    line = _one_error_line(capsys, "mjx-peg train: ")
    assert "learning_rate: must be a finite number, got nan" in line
    assert not (tmp_path / "r").exists()


# ---------------------------------------------------------------------------------------
# Bad contents of every JSON file the project reads
# ---------------------------------------------------------------------------------------
BAD_JSON = {
    "a list": "[1, 2]",
    "null": "null",
    "an empty object": "{}",
    "not JSON": "{oops",
    "not UTF-8": b"\xff\xfe{}",
}


def _readers(tmp_path):
    import shutil

    from teleop.calibration import CameraToScene, load_point_pairs
    from teleop.devices.marker import MarkerConfig
    from teleop.devices.tracking import CameraIntrinsics
    from teleop.session_log import read_log
    from train.checkpoint import load_policy

    policy = tmp_path / "policy"
    shutil.copytree(pathlib.Path(__file__).parents[1] / "checkpoints" / "ddqn-cpu" / "policy", policy)
    return {
        "policy.json": (policy / "policy.json", lambda: load_policy(policy)),
        "calibration": (tmp_path / "calib.json", lambda: CameraToScene.from_json(tmp_path / "calib.json")),
        "point pairs": (tmp_path / "pairs.json", lambda: load_point_pairs(tmp_path / "pairs.json")),
        "intrinsics": (tmp_path / "K.json", lambda: CameraIntrinsics.from_json(tmp_path / "K.json")),
        "controller": (tmp_path / "c.json", lambda: MarkerConfig.from_json(tmp_path / "c.json")),
        "session log": (tmp_path / "log.jsonl", lambda: read_log(tmp_path / "log.jsonl")),
    }


@pytest.mark.parametrize("content", list(BAD_JSON), ids=list(BAD_JSON))
def test_every_json_file_with_bad_contents_is_a_value_error_naming_it(content, tmp_path):
    for name, (path, read) in _readers(tmp_path).items():
        text = BAD_JSON[content]
        if name == "session log" and content == "an empty object":
            text = '{}\n{"type": "header"}\n'  # a line without a record type
        if name == "session log" and content == "not JSON":
            text = '{oops\n{"type": "header"}\n'  # (a bad last line is a killed session's, and skipped)
        path.write_bytes(text) if isinstance(text, bytes) else path.write_text(text)
        with pytest.raises(ValueError) as caught:
            read()
        assert str(path) in str(caught.value), (name, content, caught.value)


def test_session_log_records_of_the_wrong_shape_name_their_line(tmp_path):
    from teleop.session_log import read_log

    log = tmp_path / "log.jsonl"
    cases = {
        '{"type": "tick", "t": "x"}': "line 2: t must be a number, got 'x'",
        '{"type": "tick", "t": 0.1, "controller": 5}': "line 2: controller must be an object or null",
        '{"type": "tick", "t": 0.1, "controller": {"position_mm": [1, 2]}}': "position_mm must be 3 numbers",
        '{"type": "tick", "t": 0.1, "ring_mm": [0, "a", 2]}': "line 2: ring_mm must be 3 numbers",
        '{"type": "tick", "t": 0.1, "tool": {"jaw_deg": "open"}}': "line 2: tool jaw_deg must be a number",
        '{"type": "trial_start", "t": 0.1, "tool": {"position_mm": [1]}}': "line 2: tool position_mm must be 3",
    }
    for line, message in cases.items():
        log.write_text('{"type": "header", "t": 0.0}\n' + line + "\n" + '{"type": "trial_end", "t": 1.0}\n')
        with pytest.raises(ValueError, match=re.escape(message)):
            read_log(log)
