"""Shared fixtures: one environment and its compiled functions for the whole test session."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # MuJoCo's reference renderer, headless

import jax
import pytest

from mjx_peg import EnvConfig, make_env


@pytest.fixture(scope="session")
def env():
    """The default environment."""
    return make_env(EnvConfig())


@pytest.fixture(scope="session")
def jit_reset(env):
    return jax.jit(env.reset)


@pytest.fixture(scope="session")
def jit_step(env):
    return jax.jit(env.step)


@pytest.fixture(scope="session")
def jit_forward(env):
    """MJX forward kinematics of the default env's model: rebuilds a state edited via qpos."""
    from mujoco import mjx

    return jax.jit(lambda data: mjx.forward(env.mjx_model, data))


@pytest.fixture(scope="session")
def jit_batch_reset_step(env):
    """`(key, actions) -> (batch_reset(key, len(actions)), batch_step of it)`, one compile."""

    def reset_then_step(key, actions):
        states = env.batch_reset(key, actions.shape[0])
        return states, jax.vmap(env.step)(states, actions)

    return jax.jit(reset_then_step)


@pytest.fixture(scope="session")
def short_env():
    """An env truncated after 3 steps; its states have the default env's structure."""
    return make_env(EnvConfig(max_steps=3))


@pytest.fixture(scope="session")
def short_jit_step(short_env):
    return jax.jit(short_env.step)


# ---------------------------------------------------------------------------------------
# Trainer fixtures (test_train, test_checkpoint, test_multidevice): the tiny preset, compiled
# once. Every Trainer jits its own functions, so the runs that build a new one (run_training,
# the CLI) reuse the compiled programs through JAX's persistent compilation cache, kept in a
# temporary folder for this session (or JAX_COMPILATION_CACHE_DIR, if set). It must be set
# before the first compilation, hence here, at import.
# ---------------------------------------------------------------------------------------
import atexit  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402

if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
    _jax_cache_dir = tempfile.mkdtemp(prefix="mjx-peg-test-jax-cache-")
    atexit.register(shutil.rmtree, _jax_cache_dir, ignore_errors=True)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _jax_cache_dir  # subprocesses share it
    jax.config.update("jax_compilation_cache_dir", _jax_cache_dir)


@pytest.fixture(scope="session")
def tiny_config():
    from train.config import PRESETS

    return PRESETS["tiny"]


@pytest.fixture(scope="session")
def tiny_trainer(tiny_config):
    from train.loop import Trainer

    return Trainer(tiny_config)


@pytest.fixture(scope="session")
def tiny_history(tiny_trainer):
    """Host copies of the tiny trainer's state before and after each of 3 epochs, and the logs.

    states[e] is the state after e epochs (states[0]: initial); logs[e - 1] is epoch e's log.
    Learning starts in epoch 2 (the first with `batch_size` stored transitions).
    """
    state = tiny_trainer.init()
    states, logs = [jax.device_get(state)], []
    for _ in range(3):
        state, log = tiny_trainer.epoch(state)  # donates its argument: copy to host first
        states.append(jax.device_get(state))
        logs.append(jax.device_get(log))
    return {"states": states, "logs": logs}


@pytest.fixture(scope="session")
def tiny_run(tiny_config, tmp_path_factory):
    """A whole tiny training run (4 epochs, evaluations and checkpoints every 2) and its output."""
    from train.run import run_training

    run_dir = tmp_path_factory.mktemp("tiny_run") / "run"
    result = run_training(tiny_config, run_dir, progress=False)
    return run_dir, result


class BackgroundJobs(dict):
    """{name: (Popen, folder)} of the jobs started by the `background_jobs` fixture."""

    def result(self, name: str, timeout: float):
        """Waits for job `name` and returns the JSON it printed after "RESULT "."""
        import json

        job, folder = self[name]
        returncode = job.wait(timeout=timeout)
        assert returncode == 0, f"background job {name} failed:\n" + (folder / "stderr").read_text()[-4000:]
        lines = (folder / "stdout").read_text().splitlines()
        return json.loads(next(line for line in lines if line.startswith("RESULT "))[len("RESULT ") :])


@pytest.fixture(scope="session")
def background_jobs(request, tmp_path_factory):
    """Subprocess jobs, all started when the session starts: XLA compiles on one core, so a job
    that compiles its own programs (over 4 forced CPU devices, or a learning run) runs beside
    the tests in this process.

    A test module declares `BACKGROUND_JOBS = {name: (argv, env)}`; job `name` starts if a
    selected test uses a fixture called `name + "_job"`, with an empty folder of its own as its
    last argument, where its stdout and stderr go too. The jobs still running at the end of
    the session are killed.
    """
    import subprocess

    jobs = BackgroundJobs()
    for item in request.session.items:
        for name, (argv, env) in getattr(item.module, "BACKGROUND_JOBS", {}).items():
            if name in jobs or f"{name}_job" not in item.fixturenames:
                continue
            folder = tmp_path_factory.mktemp(name)
            with (folder / "stdout").open("w") as stdout, (folder / "stderr").open("w") as stderr:
                job = subprocess.Popen([*argv, str(folder)], env=env, stdout=stdout, stderr=stderr, text=True)
            jobs[name] = (job, folder)
    yield jobs
    for job, _ in jobs.values():
        if job.poll() is None:
            job.kill()
            job.wait()


@pytest.fixture(scope="session", autouse=True)
def _start_background_jobs(background_jobs):
    """Starts the background jobs before the first test."""
