"""XLA flags that mjx-peg sets for the process before JAX starts its backends.

XLA's CPU runtime (jaxlib 0.10.2) can deadlock while it runs a vmapped MJX step with the
thunk scheduler that it picks by default, the "concurrency optimized" one: every worker waits
for work and the caller waits for the result, forever. On the 2-core machines of this
project a batch of 256 or more envs hung within two calls; 8 or 64 envs ran 50 calls. The
other scheduler ran 1024 envs for 200 calls, and the env step of 64 envs 22% faster, so
mjx-peg turns the default one off. A flag set in `XLA_FLAGS` by the user, either way, is left as it is.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import MutableMapping

CPU_SCHEDULER_FLAG = "xla_cpu_enable_concurrency_optimized_scheduler"


def with_default_flags(xla_flags: str) -> str:
    """`xla_flags` (an `XLA_FLAGS` value) with mjx-peg's defaults added where it sets nothing."""
    if CPU_SCHEDULER_FLAG in xla_flags:
        return xla_flags
    return f"{xla_flags} --{CPU_SCHEDULER_FLAG}=false".strip()


def apply_default_flags(environ: MutableMapping[str, str] = os.environ) -> bool:
    """Adds mjx-peg's default XLA flags to `environ["XLA_FLAGS"]`; True if it changed anything.

    XLA reads the variable when JAX starts its first backend. If that has already happened,
    the flags cannot take effect any more, and a RuntimeWarning says so.
    """
    current = environ.get("XLA_FLAGS", "")
    updated = with_default_flags(current)
    if updated == current:
        return False
    environ["XLA_FLAGS"] = updated
    if environ is os.environ and _backends_started():
        warnings.warn(
            f"JAX started before mjx_peg was imported, so --{CPU_SCHEDULER_FLAG}=false is not in "
            "effect: large batches of envs can hang on the CPU. Import mjx_peg first, or set the "
            "flag in XLA_FLAGS.",
            RuntimeWarning,
            stacklevel=2,
        )
    return True


def _backends_started() -> bool:
    try:
        from jax._src import xla_bridge
    except ImportError:  # JAX not installed yet, or its layout changed: nothing started here
        return False
    return bool(getattr(xla_bridge, "backends_are_initialized", lambda: False)())
