"""Checkpoints: the full training state for resuming, and small policies for deployment.

A run folder holds
    config.json            the TrainConfig of the run
    checkpoints/EPOCH/     orbax: networks, optimizer, replay, envs, RNG, counters (resume)
    policy/                the latest evaluated policy: orbax params + policy.json
A policy folder is all the interactive runtime needs: `load_policy` rebuilds the network from
policy.json's configs, without the training loop. Orbax writes each checkpoint into a
temporary folder and renames it when complete, and `export_policy` swaps folders the same
way, so a kill during a save leaves the previous checkpoint loadable.
"""

from __future__ import annotations

import collections
import concurrent.futures
import dataclasses
import json
import os
import pathlib
import shutil
import threading
import typing

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from mjx_peg.config import EnvConfig
from mjx_peg.task import NUM_ACTIONS, action_table
from train.config import NetworkConfig, TrainConfig
from train.networks import QNetwork, without_aux_head

POLICY_FORMAT = 1
POLICY_FILE = "policy.json"
CONFIG_FILE = "config.json"

_SAVES = threading.Lock()
"""Held through every orbax save of this module. orbax 0.12's saves share process-wide
signalling state (operation ids, step-folder signals): two saves in flight at once, in two
threads, collide (a step's temporary folder made twice, a write into a folder the other removed,
a 300 s wait for a signal that never comes). A run writes its policy folders in one thread and
its checkpoints in another, so every save is synchronous and takes this lock."""


class CheckpointError(ValueError):
    """A checkpoint or policy folder is missing, incomplete or corrupt."""


# ------------------------------------------------------------------------------------
# Configs as JSON
# ------------------------------------------------------------------------------------
def config_to_dict(config) -> dict:
    """A (nested) config dataclass as plain JSON-able data."""
    return dataclasses.asdict(config)


def _from_dict(cls, data: dict):
    if not isinstance(data, dict):
        raise ValueError(f"{cls.__name__}: expected an object, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - fields
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown field(s) {sorted(unknown)}")
    kwargs = {}
    for name, value in data.items():
        hint = hints[name]
        if dataclasses.is_dataclass(hint):
            value = _from_dict(hint, value)
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[name] = value
    return cls(**kwargs)


def env_config_from_dict(data: dict) -> EnvConfig:
    return _from_dict(EnvConfig, data)


def train_config_from_dict(data: dict) -> TrainConfig:
    return _from_dict(TrainConfig, data)


def write_json_atomic(path: pathlib.Path, payload: dict) -> None:
    """Writes JSON to a temporary file and renames it over `path`."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(payload, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)


# ------------------------------------------------------------------------------------
# Full training state (resume)
# ------------------------------------------------------------------------------------
class RunCheckpoints:
    """Full-state checkpoints of one run, by epoch.

    `save` returns once it holds a copy of the state, and writes it in a background thread.
    `snapshot_on_device`: None (default) copies the state on the device when the device has
    room for a copy, and the thread brings it to host memory; otherwise (and on CPU, whose
    memory is the host's) `save` copies to host memory itself. True or False forces one way.
    """

    def __init__(self, run_dir: pathlib.Path, keep: int, snapshot_on_device: bool | None = None):
        self.directory = pathlib.Path(run_dir).absolute() / "checkpoints"
        options = ocp.CheckpointManagerOptions(max_to_keep=keep, create=True, enable_async_checkpointing=False)
        self._manager = ocp.CheckpointManager(self.directory, options=options)
        self._snapshot_on_device = snapshot_on_device
        self._copier = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="checkpoint-copy")
        self._copying: concurrent.futures.Future | None = None

    def latest_epoch(self) -> int | None:
        """The epoch of the newest complete checkpoint (waits for a save in progress)."""
        self.wait()
        return self._manager.latest_step()

    def save(self, epoch: int, state) -> None:
        """Snapshots `state`, then writes it in the background.

        Returns once the caller may donate or overwrite `state` (the training epoch donates
        it): after a copy on the device (see the class), else after the copy to host memory.
        A save still in progress is waited for first: at most one checkpoint is in flight, and
        orbax renames it into place only when complete.
        """
        self.wait()
        leaves = _nonempty_leaves(state)
        on_device = self._snapshot_on_device
        if on_device is None:
            on_device = _device_has_room_for(leaves)
        if on_device:
            snapshot = jax.tree.map(jnp.copy, leaves)
        else:  # a copy: on CPU a jax array's host view is its buffer, which the next epoch reuses
            snapshot = jax.tree.map(lambda leaf: np.array(leaf, copy=True), leaves)
        self._copying = self._copier.submit(self._write, epoch, snapshot)

    def _write(self, epoch: int, leaves: dict) -> None:
        on_host = jax.device_get(leaves)
        with _SAVES:
            self._manager.save(epoch, args=ocp.args.StandardSave(on_host), force=True)

    def wait(self) -> None:
        """Blocks until the save in progress (if any) is on disk; raises its error, if any."""
        copying, self._copying = self._copying, None
        if copying is not None:
            copying.result()
        self._manager.wait_until_finished()

    def check_matches(self, epoch: int, abstract_state, config_path: pathlib.Path) -> None:
        """Raises CheckpointError if the checkpoint of `epoch` does not hold the arrays of
        `abstract_state` (shapes from `jax.eval_shape`): read from its metadata, before compiling.

        A mismatch means the run's `config_path` was edited after the run started.
        """
        expected = {
            key: (tuple(leaf.shape), np.dtype(leaf.dtype)) for key, leaf in _nonempty_leaves(abstract_state).items()
        }
        try:
            metadata = ocp.StandardCheckpointer().metadata(self.directory / str(epoch) / "default").item_metadata
            saved = {key: (tuple(leaf.shape), np.dtype(leaf.dtype)) for key, leaf in metadata.items()}
        except (FileNotFoundError, ValueError, KeyError, AttributeError, TypeError) as error:
            raise CheckpointError(f"checkpoint {self.directory / str(epoch)}: unreadable: {error}") from None
        differing = [key for key in expected if saved.get(key) != expected[key]] + [
            k for k in saved if k not in expected
        ]
        if differing:
            key = differing[0]
            raise CheckpointError(
                f"checkpoint {self.directory / str(epoch)} does not match {config_path}: array {key} is "
                f"{saved.get(key, 'absent')} in the checkpoint and {expected.get(key, 'absent')} by the config "
                f"({len(differing)} arrays differ); was {config_path.name} edited after the run started, or the "
                "checkpoint written by another version of mjx-peg? Start a new run (the policy folders still load)"
            )

    def restore(self, epoch: int, abstract_state):
        """Restores the state saved at `epoch` with the shapes and shardings of `abstract_state`."""
        self.wait()
        leaves, treedef = jax.tree.flatten(abstract_state)
        try:
            saved = self._manager.restore(epoch, args=ocp.args.StandardRestore(_nonempty_leaves(abstract_state)))
        except (FileNotFoundError, ValueError, KeyError) as error:
            raise CheckpointError(f"checkpoint {self.directory / str(epoch)}: cannot restore: {error}") from None
        restored = [
            saved[str(i)] if str(i) in saved else jax.device_put(np.zeros(leaf.shape, leaf.dtype), leaf.sharding)
            for i, leaf in enumerate(leaves)
        ]
        return jax.tree.unflatten(treedef, restored)

    def close(self) -> None:
        """Waits for the save in progress, then releases orbax's resources."""
        try:
            self.wait()
        finally:
            self._copier.shutdown()
            self._manager.close()

    def __enter__(self) -> RunCheckpoints:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


_DEVICE_MEMORY_MARGIN = 1 << 30  # bytes left free on each device after a snapshot


def _device_has_room_for(leaves: dict) -> bool:
    """Whether every (non-CPU) device holding `leaves` has room for a copy of its part of them."""
    needed: collections.Counter = collections.Counter()
    for leaf in leaves.values():
        for shard in leaf.addressable_shards:
            needed[shard.device] += shard.data.nbytes
    for device, nbytes in needed.items():
        stats = device.memory_stats() if device.platform != "cpu" else None
        if not stats or "bytes_limit" not in stats:
            return False
        if stats["bytes_limit"] - stats["bytes_in_use"] < nbytes + _DEVICE_MEMORY_MARGIN:
            return False
    return True


def _nonempty_leaves(tree) -> dict:
    """The tree's leaves by flat index, without the zero-size ones orbax cannot save."""
    return {str(i): leaf for i, leaf in enumerate(jax.tree.leaves(tree)) if np.prod(leaf.shape) > 0}


# ------------------------------------------------------------------------------------
# Policies (deployment)
# ------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Policy:
    """A trained Q-network and the env it was trained for."""

    network_config: NetworkConfig
    env_config: EnvConfig
    params: dict
    metadata: dict
    path: pathlib.Path | None = None
    """The folder it was loaded from."""

    def describe(self) -> str:
        """What it is, in one line: its epoch and greedy success at training, its frames."""
        m, render = self.metadata, self.env_config.render
        frames = f"{render.image_size}x{render.image_size}x{render.frame_stack} frames"
        if "epoch" not in m or "success_rate" not in m:
            return frames
        episodes = m.get("episodes", "?")
        return f"epoch {m['epoch']}, {m['success_rate']:.1%} greedy success over {episodes} episodes; {frames}"

    @property
    def network(self) -> QNetwork:
        return QNetwork(self.network_config, NUM_ACTIONS)

    def q_values(self, obs):
        """Action values for observations (..., H, W, stack) uint8."""
        return self.network.apply(self.params, obs)

    def act(self, obs) -> jax.Array:
        """Greedy action indices."""
        return jnp.argmax(self.q_values(obs), axis=-1)


def _abstract_params(network_config: NetworkConfig, env_config: EnvConfig):
    network = QNetwork(network_config, NUM_ACTIONS)
    obs = jnp.zeros((1, *env_config.observation_shape), jnp.uint8)
    return jax.eval_shape(network.init, jax.random.PRNGKey(0), obs)


def export_policy(path: pathlib.Path, params, config: TrainConfig, metadata: dict) -> None:
    """Writes a policy folder (params + policy.json), replacing any old one atomically."""
    path = pathlib.Path(path).absolute()
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    checkpointer = ocp.Checkpointer(ocp.StandardCheckpointHandler())  # synchronous (see `_SAVES`)
    on_host = jax.device_get(without_aux_head(params))  # acting needs no aux head
    with _SAVES:
        checkpointer.save(tmp / "params", args=ocp.args.StandardSave(on_host))
    sidecar = {
        "format": POLICY_FORMAT,
        "network": config_to_dict(config.network),
        "env": config_to_dict(config.env),
        "num_actions": NUM_ACTIONS,
        "action_table": action_table(config.env.dx_mm, config.env.dy_mm, config.env.droll_deg).tolist(),
        "metadata": metadata,
    }
    write_json_atomic(tmp / POLICY_FILE, sidecar)
    old = path.with_name(f".{path.name}.old-{os.getpid()}")
    if path.exists():
        os.replace(path, old)
    os.replace(tmp, path)
    shutil.rmtree(old, ignore_errors=True)


def _moved_aside(path: pathlib.Path) -> pathlib.Path:
    """`path`, or the old policy that an interrupted `export_policy` moved aside from it.

    The swap renames the old folder to `.NAME.old-PID` and then the new one to `path`; a kill
    between the two renames leaves no `path`, and the old folder, complete, beside it.
    """
    if path.exists():
        return path
    moved = [p for p in path.parent.glob(f".{path.name}.old-*") if (p / POLICY_FILE).is_file()]
    return max(moved, key=lambda p: p.stat().st_mtime) if moved else path


RUN_POLICY_DIRS = ("best_policy", "policy")
"""A run folder's policies, in the order a run folder is read as one policy."""


def policy_folder(path: str | os.PathLike) -> pathlib.Path:
    """The policy folder `path` names: itself if it holds a policy, else a run folder's
    `best_policy/`, else its `policy/` (else `path`, for `load_policy` to name what is missing)."""
    path = pathlib.Path(path)
    for candidate in (path, *(path / name for name in RUN_POLICY_DIRS)):
        if (candidate / POLICY_FILE).is_file():
            return candidate
    return path


def load_policy(path: str | os.PathLike) -> Policy:
    """Loads a policy folder (or a run folder, using its `best_policy/`, else its `policy/`, as
    `mjx-peg eval` does).

    Raises:
        CheckpointError: naming the path, if it is missing, incomplete or corrupt.
    """
    path = _moved_aside(pathlib.Path(path).absolute())
    if not (path / POLICY_FILE).is_file():
        for name in RUN_POLICY_DIRS:
            if (_moved_aside(path / name) / POLICY_FILE).is_file():
                path = _moved_aside(path / name)
                break
    sidecar_path = path / POLICY_FILE
    if not path.exists():
        raise CheckpointError(f"checkpoint {path}: no such file or directory")
    if not sidecar_path.is_file():
        raise CheckpointError(f"checkpoint {path}: not a policy folder (no {POLICY_FILE})")
    try:
        sidecar = json.loads(sidecar_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise CheckpointError(f"checkpoint {sidecar_path}: malformed JSON: {error}") from None
    try:
        if not isinstance(sidecar, dict):
            raise ValueError(f"expected a JSON object, got {type(sidecar).__name__}")
        if sidecar.get("format") != POLICY_FORMAT:
            raise ValueError(f"unsupported format {sidecar.get('format')!r} (expected {POLICY_FORMAT})")
        if sidecar.get("num_actions") != NUM_ACTIONS:
            raise ValueError(f"num_actions is {sidecar.get('num_actions')!r}, expected {NUM_ACTIONS}")
        network_config = _from_dict(NetworkConfig, sidecar["network"])
        env_config = env_config_from_dict(sidecar["env"])
    except (KeyError, TypeError, ValueError) as error:
        raise CheckpointError(f"checkpoint {sidecar_path}: invalid sidecar: {error}") from None
    params_path = path / "params"
    if not params_path.is_dir():
        raise CheckpointError(f"checkpoint {path}: missing params/")
    abstract = _abstract_params(network_config, env_config)
    try:
        params = ocp.StandardCheckpointer().restore(params_path, abstract)
    except Exception as error:  # orbax raises many kinds for damaged files
        first_line = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise CheckpointError(f"checkpoint {params_path}: corrupt or incompatible params: {first_line}") from None
    params = jax.tree.map(np.asarray, params)
    return Policy(network_config, env_config, params, sidecar.get("metadata", {}), path)
