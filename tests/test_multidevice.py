"""Sharding over several devices gives the single-device results.

JAX fixes the number of CPU devices when it starts, so this runs in a subprocess with
`--xla_force_host_platform_device_count=4`: the tiny preset (4 envs, batches of 8) for a few
epochs, once over 4 devices and once with `Trainer(config, devices=jax.devices()[:1])`.
"""

import os
import sys
import textwrap

import numpy as np
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NUM_DEVICES = 4
EPOCHS = 3  # learning starts in epoch 2

JOB = (
    textwrap.dedent(
        """
    import dataclasses, json, sys
    import jax
    import numpy as np
    from train.config import PRESETS
    from train.loop import Trainer

    assert len(jax.devices()) == NUM_DEVICES, jax.devices()
    config = PRESETS["tiny"]
    out = {}
    for name, devices in (("sharded", None), ("single", jax.devices()[:1])):
        trainer = Trainer(config, devices=devices)
        state = trainer.init()
        if name == "sharded":
            assert len(state.env_state.obs.sharding.device_set) == NUM_DEVICES
            assert state.replay.items.frame.sharding.shard_shape(state.replay.items.frame.shape)[1] == 1
        losses, q_means = [], []
        for _ in range(EPOCHS):
            state, log = trainer.epoch(state)
            losses.append(float(log.loss))
            q_means.append(float(log.q_mean))
        out[name] = {
            "losses": losses,
            "q_means": q_means,
            "devices": len(state.params["params"]["Dense_0"]["kernel"].sharding.device_set),
            "env_steps": int(state.env_steps),
            "grad_steps": int(state.grad_steps),
            "params": [np.asarray(x).ravel().tolist() for x in jax.tree.leaves(state.params)],
            "target": [np.asarray(x).ravel().tolist() for x in jax.tree.leaves(state.target_params)],
            "episode_return": np.asarray(state.episode_return).tolist(),
            "frames": np.asarray(state.replay.items.frame).astype(np.int64).sum(axis=(2, 3)).tolist(),
        }
        on_host = trainer.to_host(state.env_state)
        out[name]["to_host"] = [
            [type(x).__name__, list(x.shape), float(np.asarray(x, np.float64).sum())]
            for x in jax.tree.leaves(on_host)
        ]
    errors = {}
    for field, value in (("num_envs", 6), ("batch_size", 6)):
        try:
            Trainer(dataclasses.replace(config, **{field: value}))
        except ValueError as error:
            errors[field] = str(error)
    out["errors"] = errors
    print("RESULT " + json.dumps(out))
    """
    )
    .replace("NUM_DEVICES", str(NUM_DEVICES))
    .replace("EPOCHS", str(EPOCHS))
)


ENV = {
    **os.environ,
    "JAX_PLATFORMS": "cpu",
    "XLA_FLAGS": f"--xla_force_host_platform_device_count={NUM_DEVICES}",
    "PYTHONPATH": os.pathsep.join(filter(None, [REPO, os.environ.get("PYTHONPATH")])),
}
# Started with the session (conftest.background_jobs), so it compiles beside the other tests.
BACKGROUND_JOBS = {"multidevice": ([sys.executable, "-c", JOB], ENV)}


@pytest.fixture(scope="module")
def multidevice_job(background_jobs):
    return background_jobs


@pytest.fixture(scope="module")
def results(multidevice_job):
    return multidevice_job.result("multidevice", timeout=900)


def test_sharded_epochs_match_one_device(results):
    sharded, single = results["sharded"], results["single"]
    assert sharded["devices"] == NUM_DEVICES and single["devices"] == 1
    assert sharded["env_steps"] == single["env_steps"] == EPOCHS * 16
    assert sharded["grad_steps"] == single["grad_steps"] == 2 * (EPOCHS - 1)
    assert np.isnan(sharded["losses"][0]) and np.isnan(single["losses"][0])
    np.testing.assert_allclose(sharded["losses"][1:], single["losses"][1:], rtol=1e-4)
    np.testing.assert_allclose(sharded["q_means"][1:], single["q_means"][1:], rtol=1e-4)
    for key in ("params", "target"):
        for a, b in zip(sharded[key], single[key], strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(sharded["episode_return"], single["episode_return"], rtol=1e-4, atol=1e-4)
    # The envs saw the same frames (sums per time slot and env), up to rare 1-level roundings.
    np.testing.assert_allclose(sharded["frames"], single["frames"], atol=64)
    # And the params did move, so the comparison has teeth.
    assert not np.allclose(np.concatenate(single["params"]), np.concatenate(single["target"]))


def test_to_host_gathers_every_shard_as_numpy(results):
    sharded, single = results["sharded"], results["single"]
    assert sharded["to_host"] and all(kind == "ndarray" for kind, _, _ in sharded["to_host"])
    assert [shape for _, shape, _ in sharded["to_host"]] == [shape for _, shape, _ in single["to_host"]]
    assert any(shape and shape[0] == 4 for _, shape, _ in sharded["to_host"])  # the envs' axis, whole
    np.testing.assert_allclose(
        [total for _, _, total in sharded["to_host"]], [total for _, _, total in single["to_host"]], rtol=1e-3, atol=64
    )


def test_batches_must_divide_by_the_device_count(results):
    errors = results["errors"]
    assert set(errors) == {"num_envs", "batch_size"}
    assert errors["num_envs"].startswith("num_envs:") and str(NUM_DEVICES) in errors["num_envs"]
    assert errors["batch_size"].startswith("batch_size:")
