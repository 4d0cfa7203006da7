"""Data-parallel training across processes (`jax.distributed` on loopback) gives the one-process results.

Two worker processes with 2 forced CPU devices each join one `jax.distributed` cluster over
127.0.0.1 (gloo collectives) and run the tiny preset for a few epochs with `Trainer(config)`,
which spans all 4 devices of both processes. The same epochs in one process over 4 forced
devices come from `tests/test_multidevice.py`'s background job; both must agree.
"""

import socket
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import test_multidevice
from test_multidevice import ENV as MULTIDEVICE_ENV
from test_multidevice import EPOCHS, NUM_DEVICES

NUM_PROCESSES = 2
EVAL_EPISODES = 8

WORKER = (
    textwrap.dedent(
        """
    import json, sys
    import jax
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    address, num_processes, process_id = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    jax.distributed.initialize(coordinator_address=address, num_processes=num_processes, process_id=process_id)
    import numpy as np
    from train.config import PRESETS
    from train.loop import Trainer

    trainer = Trainer(PRESETS["tiny"])
    state = trainer.init()
    losses = []
    for _ in range(EPOCHS):
        state, log = trainer.epoch(state)
        losses.append(float(trainer.to_host(log.loss)))
    host = trainer.to_host(state)
    evaluation = trainer.to_host(trainer.evaluate(state.params, seed=3, num_episodes=EVAL_EPISODES))
    print("RESULT " + json.dumps({
        "process_index": jax.process_index(),
        "process_count": jax.process_count(),
        "devices": len(state.params["params"]["Dense_0"]["kernel"].sharding.device_set),
        "local_devices": jax.local_device_count(),
        "losses": losses,
        "env_steps": int(host.env_steps),
        "grad_steps": int(host.grad_steps),
        "params": [np.asarray(x).ravel().tolist() for x in jax.tree.leaves(host.params)],
        "episode_return": host.episode_return.tolist(),
        "eval_final_d": evaluation.final_distance_mm.tolist(),
    }), flush=True)
    jax.distributed.shutdown()
    """
    )
    .replace("EPOCHS", str(EPOCHS))
    .replace("EVAL_EPISODES", str(EVAL_EPISODES))
)

LAUNCHER = textwrap.dedent(
    """
    import json, os, socket, subprocess, sys
    worker, num_processes, local_devices, folder = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        address = f"127.0.0.1:{s.getsockname()[1]}"
    env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={local_devices}"}
    def log(i, kind):
        return os.path.join(folder, f"worker{i}.{kind}")

    workers = []
    for i in range(num_processes):  # output to files: a worker blocked on a full pipe never reaches shutdown
        with open(log(i, "out"), "w") as out, open(log(i, "err"), "w") as err:
            argv = [sys.executable, "-c", worker, address, str(num_processes), str(i)]
            workers.append(subprocess.Popen(argv, env=env, stdout=out, stderr=err, text=True))
    results = []
    for i, w in enumerate(workers):
        if w.wait(timeout=1200):
            sys.exit(f"worker {i} exited with {w.returncode}:\\n" + open(log(i, "err")).read()[-3000:])
        lines = open(log(i, "out")).read().splitlines()
        results.append(json.loads(next(l for l in lines if l.startswith("RESULT "))[len("RESULT "):]))
    print("RESULT " + json.dumps(results))
    """
)
# Started with the session (conftest.background_jobs), so it compiles beside the other tests.
BACKGROUND_JOBS = {
    **test_multidevice.BACKGROUND_JOBS,  # the one-process reference
    "distributed": (
        [sys.executable, "-c", LAUNCHER, WORKER, str(NUM_PROCESSES), str(NUM_DEVICES // NUM_PROCESSES)],
        {key: value for key, value in MULTIDEVICE_ENV.items() if key != "XLA_FLAGS"},
    ),
}


@pytest.fixture(scope="module")
def distributed_job(background_jobs):
    return background_jobs


@pytest.fixture(scope="module")
def multidevice_job(background_jobs):
    return background_jobs


@pytest.fixture(scope="module")
def workers(distributed_job):
    return distributed_job.result("distributed", timeout=1500)


def test_the_workers_form_one_cluster(workers):
    assert sorted(w["process_index"] for w in workers) == list(range(NUM_PROCESSES))
    for w in workers:
        assert w["process_count"] == NUM_PROCESSES
        assert w["local_devices"] == NUM_DEVICES // NUM_PROCESSES
        assert w["devices"] == NUM_DEVICES  # the params are replicated over both processes' devices


def test_every_process_sees_the_same_state(workers):
    first, *others = workers
    for other in others:
        assert other["losses"][1:] == first["losses"][1:]
        assert other["episode_return"] == first["episode_return"]
        for a, b in zip(first["params"], other["params"], strict=True):
            np.testing.assert_array_equal(a, b)


def test_two_processes_match_one_process_over_as_many_devices(workers, multidevice_job):
    single_process = multidevice_job.result("multidevice", timeout=900)["sharded"]
    worker = workers[0]
    assert worker["env_steps"] == single_process["env_steps"] and worker["grad_steps"] == single_process["grad_steps"]
    assert np.isnan(worker["losses"][0])  # learning starts in the second epoch
    np.testing.assert_allclose(worker["losses"][1:], single_process["losses"][1:], rtol=1e-4)
    for a, b in zip(worker["params"], single_process["params"], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(worker["episode_return"], single_process["episode_return"], rtol=1e-4, atol=1e-4)
    assert len(worker["eval_final_d"]) == EVAL_EPISODES and np.all(np.isfinite(worker["eval_final_d"]))


def test_run_training_refuses_several_processes_with_a_clear_message(tmp_path):
    """`run_training` writes from one process; under jax.distributed it says so before it starts."""
    worker = textwrap.dedent(
        """
        import sys
        import jax
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
        jax.distributed.initialize(coordinator_address=sys.argv[1], num_processes=2, process_id=int(sys.argv[2]))
        from train.config import PRESETS
        from train.run import run_training
        try:
            run_training(PRESETS["tiny"], sys.argv[3] + "/run" + sys.argv[2], progress=False)
        except RuntimeError as error:
            print("REFUSED", error, flush=True)
        jax.distributed.shutdown()
        """
    )
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        address = f"127.0.0.1:{s.getsockname()[1]}"
    env = {key: value for key, value in MULTIDEVICE_ENV.items() if key != "XLA_FLAGS"}
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", worker, address, str(i), str(tmp_path)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    outputs = [p.communicate(timeout=300) for p in procs]
    for p, (out, err) in zip(procs, outputs, strict=True):
        assert p.returncode == 0, err[-2000:]
        assert "REFUSED run_training: 2 processes" in out
    assert not any(tmp_path.iterdir())  # nothing was written
