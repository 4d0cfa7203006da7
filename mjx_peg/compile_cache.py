"""JAX's persistent compilation cache for the `mjx-peg` commands that compile.

Compiling the env step and a training epoch takes most of a short run (on one H200 6 to 26 s
a program of the `gpu` presets, most of their time to 95%; 20 to 60 s a program on a 2-core
CPU). With the cache on, a later process that compiles the same program (same config, same
shapes, same JAX and device) loads it from disk instead. Small programs are cached too: the
renderer's static layer, the copies of the state for checkpoints, the random key and the like
compile in well under a second each on a GPU, but a run has a dozen or more of them, and
without the cache it compiles every one of them again.

    MJX_PEG_COMPILE_CACHE=DIR    cache in DIR (default: ~/.cache/mjx-peg/jax)
    MJX_PEG_COMPILE_CACHE=off    no persistent cache

JAX's own `JAX_COMPILATION_CACHE_DIR`, when set, wins. `mjx-peg bench` measures compile times,
so it uses the cache only where `MJX_PEG_COMPILE_CACHE` asks for it explicitly.
"""

from __future__ import annotations

import os
import pathlib

import jax

ENV_VAR = "MJX_PEG_COMPILE_CACHE"
DEFAULT_DIR = pathlib.Path("~/.cache/mjx-peg/jax")
_OFF = ("off", "0", "none", "false", "")


def cache_dir_from_environment(default_on: bool = True) -> pathlib.Path | None:
    """The cache folder `MJX_PEG_COMPILE_CACHE` names (None: off); unset, the default folder
    if `default_on`."""
    value = os.environ.get(ENV_VAR)
    if value is None:
        return DEFAULT_DIR.expanduser() if default_on else None
    if value.strip().lower() in _OFF:
        return None
    return pathlib.Path(value).expanduser()


def enable_compile_cache(directory: str | os.PathLike | None, min_compile_seconds: float = 0.0) -> pathlib.Path | None:
    """Caches every compilation of this process that takes at least `min_compile_seconds` in `directory`
    (by default every one).

    Returns the folder, or None (and changes nothing) when `directory` is None. Raises
    ValueError when the folder cannot be created or written.
    """
    if directory is None:
        return None
    path = pathlib.Path(directory).expanduser().absolute()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ValueError(f"{ENV_VAR}: cannot create the compile cache folder {path}: {error.strerror}") from None
    if not os.access(path, os.W_OK):
        raise ValueError(f"{ENV_VAR}: the compile cache folder {path} is not writable")
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", min_compile_seconds)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path


def enable_from_environment(default_on: bool = True) -> pathlib.Path | None:
    """`enable_compile_cache` on the folder the environment names; see the module docstring."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return pathlib.Path(os.environ["JAX_COMPILATION_CACHE_DIR"])  # JAX applied it at import
    return enable_compile_cache(cache_dir_from_environment(default_on))
