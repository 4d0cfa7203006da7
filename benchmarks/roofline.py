"""A roofline for compiled programs: XLA's cost analysis against the device's measured ceilings.

`cost_per_call` reads the FLOP and the bytes XLA counts for a compiled program (every fusion's
operands and outputs: the memory traffic if nothing stays in cache). `measure_ceilings` times
what the device does at best with each: a copy of a large array (bytes/s) and a long chain of
float32 multiply-adds fused into one kernel (FLOP/s). `roofline` then says which of the two
bounds a program's measured rate, and how close to the bound it runs.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp

_FMA_CHAIN = 1024  # multiply-adds per element in the FLOP probe: far more arithmetic than traffic


def cost_per_call(compiled) -> dict:
    """{"flop", "bytes"} of one call of a compiled program (`jax.jit(f).lower(...).compile()`),
    as XLA's cost analysis counts them; 0 where the backend reports nothing."""
    analysis = compiled.cost_analysis()
    if isinstance(analysis, (list, tuple)):  # older JAX: one dict per program
        analysis = analysis[0] if analysis else {}
    analysis = analysis or {}
    return {"flop": float(analysis.get("flops", 0.0)), "bytes": float(analysis.get("bytes accessed", 0.0))}


def _best_seconds(fn, x, calls: int) -> float:
    jax.block_until_ready(fn(x))
    best = float("inf")
    for _ in range(calls):
        start = time.perf_counter()
        jax.block_until_ready(fn(x))
        best = min(best, time.perf_counter() - start)
    return best


def measure_ceilings(num_elements: int | None = None, calls: int = 10) -> dict:
    """The default device's best copy bandwidth (bytes/s, read plus write) and float32
    multiply-add rate (FLOP/s), each the best of `calls` timed calls.

    `num_elements` float32 per probe: by default 2**28 (1 GiB) on an accelerator, 2**22 on the
    CPU: enough that a call takes far longer than its launch.
    """
    if num_elements is None:
        num_elements = 2**22 if jax.default_backend() == "cpu" else 2**28
    x = jnp.linspace(0.0, 1.0, num_elements, dtype=jnp.float32)
    copy = jax.jit(lambda v: v + 1.0)
    copy_s = _best_seconds(copy, x, calls)

    def fma_chain(v):
        a, b = v[0] * 0.0 + 0.999, v[-1] * 0.0 + 1e-3  # runtime values: nothing to fold
        for _ in range(_FMA_CHAIN):
            v = v * a + b
        return v

    fma_s = _best_seconds(jax.jit(fma_chain), x, calls)
    return {
        "num_elements": num_elements,
        "bytes_per_s": 2 * 4 * num_elements / copy_s,
        "flop_per_s": 2 * _FMA_CHAIN * num_elements / fma_s,
    }


def roofline(figures: dict, ceilings: dict) -> dict:
    """The bound on a program's rate from its cost per item and the device's ceilings.

    Args:
        figures: {"bytes_per_frame", "flop_per_frame", "frames_per_s"} (measured).
        ceilings: `measure_ceilings`' result.

    Returns:
        {"bound": "memory" or "compute", "bound_frames_per_s", "fraction"}: the slower of the
        two ceilings' times per item, its rate, and the measured rate as a fraction of it.
    """
    memory_s = figures["bytes_per_frame"] / ceilings["bytes_per_s"]
    compute_s = figures["flop_per_frame"] / ceilings["flop_per_s"]
    bound_s = max(memory_s, compute_s)
    if bound_s <= 0:
        return {"bound": "unknown", "bound_frames_per_s": float("inf"), "fraction": 0.0}
    return {
        "bound": "memory" if memory_s >= compute_s else "compute",
        "bound_frames_per_s": 1.0 / bound_s,
        "fraction": figures["frames_per_s"] * bound_s,
    }
