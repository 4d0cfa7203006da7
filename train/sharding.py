"""Devices of the training machinery: one mesh axis, compiled programs met by every process.

Envs, their replay columns, sampled batches and evaluation episodes are split over the mesh's
one axis, "data" (every process's devices, after `jax.distributed.initialize`); everything
else is replicated. `to_host` brings sharded results to every process.
"""

from __future__ import annotations

import jax
import numpy as np
from jax._src import distributed as jax_distributed  # the coordination client: no public barrier
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "data"
"""The mesh axis that batches are split along."""


def data_mesh(devices=None) -> Mesh:
    """A one-axis mesh over `devices` (default: all of them, every process's)."""
    return Mesh(np.array(list(devices if devices is not None else jax.devices())), (AXIS,))


def split_along(mesh: Mesh, axis: int | None) -> NamedSharding:
    """Arrays split over the mesh along their `axis` (None: replicated)."""
    if axis is None:
        return NamedSharding(mesh, PartitionSpec())
    return NamedSharding(mesh, PartitionSpec(*([None] * axis), AXIS))


def to_host(tree):
    """A pytree of (possibly sharded, possibly other processes') arrays as numpy, on every process.

    One process: `jax.device_get`, which starts every leaf's copy before it waits for any.
    """
    if jax.process_count() == 1:
        return jax.device_get(tree)
    return jax.tree.map(lambda x: np.asarray(multihost_utils.process_allgather(x, tiled=True)), tree)


_BARRIER_TIMEOUT_MS = 30 * 60 * 1000


def ready_everywhere(jitted, name: str, *args):
    """`jitted`, compiled for `args`; with several processes, only once every process has compiled it.

    A process's first collective waits about 30 s for its peers (gloo on CPU) before it fails,
    and compiling an epoch can take longer on a loaded host: compiling ahead of time and then
    meeting at the coordination service's barrier (not a collective: it waits up to 30 min)
    lets the slowest compile finish first. One process: `jitted` as is.
    """
    if jax.process_count() == 1:
        return jitted
    compiled = jitted.lower(*args).compile()
    barrier(f"{name} compiled")
    return compiled


def barrier(name: str) -> None:
    """With several processes, waits at the coordination service's barrier `name`."""
    if jax.process_count() > 1:
        client = jax_distributed.global_state.client
        client.wait_at_barrier(f"mjx-peg train: {name}", timeout_in_ms=_BARRIER_TIMEOUT_MS)
