"""Checkpoints: the policy folder round trip, and kills during saves."""

import concurrent.futures
import dataclasses
import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from train.checkpoint import (
    POLICY_FILE,
    CheckpointError,
    RunCheckpoints,
    _device_has_room_for,
    export_policy,
    load_policy,
    train_config_from_dict,
)

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def tree_equal(a, b) -> bool:
    leaves_a, leaves_b = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(leaves_a) == len(leaves_b) and all(np.array_equal(x, y) for x, y in zip(leaves_a, leaves_b, strict=True))


@pytest.fixture(scope="module")
def params(tiny_config, tiny_trainer):
    render = tiny_config.env.render
    obs = jnp.zeros((1, render.image_size, render.image_size, render.frame_stack), jnp.uint8)
    return jax.device_get(tiny_trainer.network.init(jax.random.PRNGKey(1), obs))


def test_policy_round_trip(tiny_config, tiny_trainer, params, tmp_path):
    path = tmp_path / "policy"
    export_policy(path, params, tiny_config, {"epoch": 3, "note": "round trip"})
    policy = load_policy(path)
    assert tree_equal(policy.params, params)
    assert jax.tree.structure(policy.params) == jax.tree.structure(params)
    assert policy.network_config == tiny_config.network
    assert policy.env_config == tiny_config.env
    assert policy.metadata == {"epoch": 3, "note": "round trip"}
    sidecar = json.loads((path / POLICY_FILE).read_text())
    np.testing.assert_array_equal(sidecar["action_table"], tiny_trainer.env.actions)

    render = tiny_config.env.render
    obs = jax.random.randint(
        jax.random.PRNGKey(0), (5, render.image_size, render.image_size, render.frame_stack), 0, 256
    )
    obs = obs.astype(jnp.uint8)
    assert policy.q_values(obs).shape == (5, tiny_trainer.env.num_actions)
    actions = policy.act(obs)
    assert actions.shape == (5,)
    np.testing.assert_array_equal(actions, jnp.argmax(tiny_trainer.network.apply(params, obs), axis=-1))
    assert policy.act(obs[0]).shape == ()


def test_export_replaces_the_old_policy(tiny_config, params, tmp_path):
    path = tmp_path / "policy"
    export_policy(path, params, tiny_config, {"epoch": 1})
    doubled = jax.tree.map(lambda p: 2 * p, params)
    export_policy(path, doubled, tiny_config, {"epoch": 2})
    policy = load_policy(path)
    assert policy.metadata == {"epoch": 2} and tree_equal(policy.params, doubled)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy"]  # no temporary folders left


def test_train_config_round_trips_through_json(tiny_config):
    data = json.loads(json.dumps(dataclasses.asdict(tiny_config)))
    assert train_config_from_dict(data) == tiny_config
    with pytest.raises(ValueError, match="unknown field"):
        train_config_from_dict({**data, "bogus": 1})


def test_a_run_folder_loads_its_best_policy_as_mjx_peg_eval_grades_it(tiny_config, params, tmp_path):
    from train.checkpoint import policy_folder

    run_dir = tmp_path / "run"
    export_policy(run_dir / "policy", params, tiny_config, {"epoch": 4})
    assert load_policy(run_dir).metadata == {"epoch": 4}  # no best policy: the last
    export_policy(run_dir / "best_policy", jax.tree.map(lambda p: -p, params), tiny_config, {"epoch": 2})
    assert load_policy(run_dir).metadata == {"epoch": 2} and policy_folder(run_dir) == run_dir / "best_policy"
    assert load_policy(run_dir / "policy").metadata == {"epoch": 4}


# ------------------------------------------------------------------------------------
# Kills during saves
# ------------------------------------------------------------------------------------
def test_leftover_temporary_folder_does_not_break_the_old_policy(tiny_config, params, tmp_path):
    """A kill while export_policy writes its temporary folder leaves the old policy in place."""
    run_dir = tmp_path / "run"
    path = run_dir / "policy"
    export_policy(path, params, tiny_config, {"epoch": 1})
    leftover = run_dir / ".policy.tmp-999999"  # another (killed) process's half-written export
    (leftover / "params").mkdir(parents=True)
    (leftover / "params" / "garbage").write_bytes(b"\x00" * 100)
    for where in (path, run_dir):
        policy = load_policy(where)
        assert policy.metadata == {"epoch": 1} and tree_equal(policy.params, params)
    # A later export by this process succeeds and is the one loaded.
    export_policy(path, jax.tree.map(lambda p: -p, params), tiny_config, {"epoch": 2})
    assert load_policy(run_dir).metadata == {"epoch": 2}


def test_kill_between_the_swaps_renames_leaves_the_old_policy(tiny_config, params, tmp_path):
    """export_policy moves the old folder aside, then the new one in: killed in between, the
    policy folder is missing for a moment, and the moved-aside old policy is loaded."""
    run_dir = tmp_path / "run"
    path = run_dir / "policy"
    export_policy(path, params, tiny_config, {"epoch": 1})
    export_policy(run_dir / ".policy.tmp-999999", jax.tree.map(lambda p: -p, params), tiny_config, {"epoch": 2})
    os.replace(path, run_dir / ".policy.old-999999")  # the kill comes here
    for where in (path, run_dir):
        policy = load_policy(where)
        assert policy.metadata == {"epoch": 1} and tree_equal(policy.params, params)
    with pytest.raises(CheckpointError, match="no such file"):
        load_policy(tmp_path / "elsewhere")


SAVER = textwrap.dedent(
    """
    import pathlib, sys, time
    import jax.numpy as jnp
    from train.checkpoint import RunCheckpoints

    checkpoints = RunCheckpoints(pathlib.Path(sys.argv[1]), keep=2)
    for epoch in range(1, 1000):
        state = {"big": jnp.full((8_000_000,), epoch, jnp.float32), "epoch": jnp.int32(epoch),
                 "empty": jnp.zeros((0, 3))}
        print("saving", epoch, time.perf_counter(), flush=True)
        checkpoints.save(epoch, state)
        checkpoints.wait()
        print("saved", epoch, time.perf_counter(), flush=True)
    """
)


def test_kill_during_a_save_leaves_the_previous_checkpoint(tmp_path):
    run_dir = tmp_path / "run"
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    child = subprocess.Popen(
        [sys.executable, "-c", SAVER, str(run_dir)], cwd=REPO, env=env, stdout=subprocess.PIPE, text=True
    )
    folder, killed = run_dir / "checkpoints", None
    try:
        # Kill while a save from the fourth on is seen in progress (orbax writes into
        # "<epoch>.orbax-checkpoint-tmp" and renames it when complete); a save that completes
        # before it is seen passes the turn to the next one.
        for line in child.stdout:
            what, epoch, _ = line.split()
            if what != "saving" or int(epoch) < 4:
                continue
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and killed is None:
                names = {p.name for p in folder.iterdir()} if folder.is_dir() else set()
                if epoch in names:
                    break
                if f"{epoch}.orbax-checkpoint-tmp" in names:
                    child.send_signal(signal.SIGKILL)
                    killed = int(epoch)
                time.sleep(0.001)
            if killed is not None or int(epoch) > 40:
                break
        child.wait(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
    assert killed is not None, "no save was seen in progress"
    assert child.returncode == -signal.SIGKILL
    entries = sorted(p.name for p in folder.iterdir())
    assert str(killed) not in entries and str(killed - 1) in entries, entries  # killed before it was finalized

    checkpoints = RunCheckpoints(run_dir, keep=2)
    assert checkpoints.latest_epoch() == killed - 1
    device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    abstract = {
        "big": jax.ShapeDtypeStruct((8_000_000,), jnp.float32, sharding=device),
        "epoch": jax.ShapeDtypeStruct((), jnp.int32, sharding=device),
        "empty": jax.ShapeDtypeStruct((0, 3), jnp.float32, sharding=device),
    }
    restored = checkpoints.restore(killed - 1, abstract)
    checkpoints.close()
    assert int(restored["epoch"]) == killed - 1 and restored["empty"].shape == (0, 3)
    np.testing.assert_array_equal(np.asarray(restored["big"][::100_000]), float(killed - 1))


@pytest.mark.parametrize("snapshot_on_device", [False, True], ids=["copy-to-host", "snapshot-on-device"])
def test_a_save_copies_the_state_before_it_returns(tmp_path, snapshot_on_device):
    """The epoch donates its input: a background save must not read the device arrays again."""
    checkpoints = RunCheckpoints(tmp_path / "run", keep=2, snapshot_on_device=snapshot_on_device)
    state = {"big": jnp.arange(4_000_000, dtype=jnp.float32), "epoch": jnp.int32(7)}
    checkpoints.save(7, state)
    for leaf in state.values():
        leaf.delete()  # what donation does to the caller's arrays
    device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    abstract = {
        "big": jax.ShapeDtypeStruct((4_000_000,), jnp.float32, sharding=device),
        "epoch": jax.ShapeDtypeStruct((), jnp.int32, sharding=device),
    }
    assert checkpoints.latest_epoch() == 7
    restored = checkpoints.restore(7, abstract)
    checkpoints.close()
    assert int(restored["epoch"]) == 7
    np.testing.assert_array_equal(np.asarray(restored["big"][::400_000]), np.arange(0, 4_000_000, 400_000))


def test_a_cpu_state_is_copied_to_host_memory_not_snapshot_on_the_device():
    """On CPU the device's memory is the host's: the automatic choice copies to host at once."""
    leaves = {"0": jnp.zeros((1000,), jnp.float32)}
    assert not _device_has_room_for(leaves)


def test_policy_exports_in_a_thread_beside_checkpoint_saves(tiny_config, params, tmp_path):
    """A run writes its policy folders in a thread while a checkpoint is saved in another. Two of
    orbax's saves in flight at once in one process collide (a step's temporary folder made twice,
    a write into a folder the other removed, a 300 s wait for a signal): none may overlap."""
    checkpoints = RunCheckpoints(tmp_path / "run", keep=2, snapshot_on_device=False)
    state = {"big": np.arange(2_000_000, dtype=np.float32), "epoch": np.int32(0)}
    with concurrent.futures.ThreadPoolExecutor(1) as exporter:
        for epoch in range(1, 13):
            export = exporter.submit(export_policy, tmp_path / "policy", params, tiny_config, {"epoch": epoch})
            checkpoints.save(epoch, {**state, "epoch": np.int32(epoch)})
            export.result()
            assert checkpoints.latest_epoch() == epoch
    checkpoints.close()
    assert load_policy(tmp_path / "policy").metadata == {"epoch": 12}
