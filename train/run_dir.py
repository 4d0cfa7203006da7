"""A run folder's lifecycle: one writer at a time, a fresh start where nothing can be resumed, memory.

- `RunLock`: an exclusive `fcntl.flock` on `RUN_DIR/.lock` for the whole run. A second
  `mjx-peg train` on the same folder (fresh or `--resume`) is refused with the holder's pid. The
  kernel drops the lock when its process dies, kill -9 included, so no stale lock is left.
- `set_aside_incomplete_run`: a folder whose run never saved a complete checkpoint (killed in
  its first save, stopped by a NaN before one) cannot be resumed; a fresh run there moves the
  old files into `previous-<time>/` instead of refusing, so nothing is deleted.
- `new_run_dir`: the default folder of a run, new for each run (`runs/<preset>-<time>`).
- `check_memory`: the replay buffer's size against the memory the machine has free, before
  anything is allocated.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import pathlib
import time

LOCK_FILE = ".lock"
RUNS_ROOT = pathlib.Path("runs")


def new_run_dir(preset: str, root: pathlib.Path = RUNS_ROOT) -> pathlib.Path:
    """A fresh run folder, `runs/<preset>-<YYYYmmdd-HHMMSS>` (with -2, -3 ... if that one exists)."""
    stem = f"{preset}-{time.strftime('%Y%m%d-%H%M%S')}"
    candidate, n = root / stem, 1
    while candidate.exists():
        n += 1
        candidate = root / f"{stem}-{n}"
    return candidate


class RunDirInUseError(RuntimeError):
    """Another process is writing to the run folder."""


class RunLock:
    """Holds `run_dir/.lock` exclusively while the run writes to the folder (a context manager)."""

    def __init__(self, run_dir: pathlib.Path):
        self.path = pathlib.Path(run_dir) / LOCK_FILE
        self._file = None

    def acquire(self) -> None:
        """Takes the lock; RunDirInUseError naming the holder's pid if another process has it."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        handle = open(self.path, "a+")  # noqa: SIM115 (held until release)
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "unknown"
            handle.close()
            raise RunDirInUseError(
                f"run dir {self.path.parent} is in use by process {holder} (its lock {self.path}); "
                "wait for it to end, or choose another --run-dir"
            ) from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"{os.getpid()}\n")
        handle.flush()
        self._file = handle

    def release(self) -> None:
        """Drops the lock (the file stays; an unlocked file means nobody holds it)."""
        if self._file is not None:
            with contextlib.suppress(OSError):
                self._file.truncate(0)
            fcntl.flock(self._file, fcntl.LOCK_UN)
            self._file.close()
            self._file = None

    def __enter__(self) -> RunLock:
        self.acquire()
        return self

    def __exit__(self, *exc_info) -> None:
        self.release()


def set_aside_incomplete_run(run_dir: pathlib.Path) -> pathlib.Path | None:
    """Moves a run's files (all but the lock) into `run_dir/previous-<time>/`; returns that folder.

    For a folder whose run saved no complete checkpoint: it cannot be resumed, and a fresh run
    in it must not mix its logs with the old ones. None if there was nothing to move.
    """
    run_dir = pathlib.Path(run_dir)
    entries = [p for p in run_dir.iterdir() if p.name != LOCK_FILE and not p.name.startswith("previous-")]
    if not entries:
        return None
    target = run_dir / time.strftime("previous-%Y%m%d-%H%M%S")
    suffix = 1
    while target.exists():
        target = run_dir / f"{time.strftime('previous-%Y%m%d-%H%M%S')}-{suffix}"
        suffix += 1
    target.mkdir()
    for entry in entries:
        entry.rename(target / entry.name)
    return target


def available_memory_bytes() -> int | None:
    """The host memory free for a new allocation (Linux's MemAvailable), or None where unknown."""
    try:
        for line in pathlib.Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def device_memory_bytes(device) -> int | None:
    """An accelerator's memory limit (`memory_stats()['bytes_limit']`), or None where it reports none."""
    try:
        stats = device.memory_stats()
    except Exception:
        return None
    return int(stats["bytes_limit"]) if stats and "bytes_limit" in stats else None


def check_memory(replay_bytes: int, device) -> str:
    """The replay's size against the memory it will live in: the memory (to print), or MemoryError.

    The replay lives on `device`: host memory for the CPU backend, the accelerator's otherwise.
    It is refused when it would take more than 90% of what is free there.
    """
    on_host = device.platform == "cpu"
    free = available_memory_bytes() if on_host else device_memory_bytes(device)
    where = "free host memory" if on_host else f"{device.device_kind} memory"
    if free is None:
        return f"{where}: unknown"
    if replay_bytes > 0.9 * free:
        raise MemoryError(
            f"buffer_size: the replay needs {replay_bytes / 2**30:.2f} GiB, and the {where} is "
            f"{free / 2**30:.2f} GiB; lower --config.buffer-size (or the frame size)"
        )
    return f"{free / 2**30:.1f} GiB {where}"
