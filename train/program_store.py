"""Traced training programs kept on disk, so that a later run skips tracing them.

JAX's persistent compile cache (`mjx_peg.compile_cache`) keeps compiled programs, keyed by the
lowered program, so every process still traces its programs first: Python running the env,
MJX's kinematics and the learner, seconds of the start of a run (5 to 10 s of a GPU preset's
on the hosts measured, 10 to 17 s of the `cpu` preset's on a 2-core CPU). A `ProgramStore` keeps each traced program as
`jax.export` serialized StableHLO. A later run with the same code, config and devices loads it
instead of tracing, lowers it in a fraction of a second and finds its compiled form in the
compile cache.

A program is stored under a key that covers everything its trace depends on: the program's
name, the training config, the bytes of the `mjx_peg` and `train` packages (code and scene
assets), the versions of JAX (with jaxlib and its CUDA plugin), MuJoCo, Flax, optax, chex and
numpy, the backend, device kind and count, and `XLA_FLAGS`. Change any of them and the run
traces again. Programs are exported flat (a list of arrays in, a list out) with their pytree
structures pickled beside them. An entry that cannot be read is traced again and replaced,
with a warning.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.metadata
import os
import pathlib
import pickle
import warnings
from collections.abc import Callable

import jax
from jax import export

SUFFIX = ".jaxexport"
PACKAGES = ("mjx_peg", "train")
"""The packages whose bytes are part of every key: the code that traces the programs."""
LIBRARIES = ("jax", "jaxlib", "jax-cuda12-plugin", "mujoco", "mujoco-mjx", "flax", "optax", "chex", "numpy")
_TRITON_CALL = "__gpu$xla.gpu.triton"  # the Pallas kernel's custom call on a GPU


@dataclasses.dataclass(frozen=True)
class StoredProgram:
    """A traced program: its flat `jax.export.Exported` and its pytree structures."""

    exported: export.Exported
    in_tree: jax.tree_util.PyTreeDef
    out_tree: jax.tree_util.PyTreeDef

    @classmethod
    def trace(cls, fn: Callable, *args) -> StoredProgram:
        """`fn` traced and exported for `args` (arrays or `jax.ShapeDtypeStruct`s)."""
        leaves, in_tree = jax.tree.flatten(args)
        trees = {}

        def flat(*leaves):
            out_leaves, trees["out"] = jax.tree.flatten(fn(*jax.tree.unflatten(in_tree, leaves)))
            return out_leaves

        shapes = [jax.ShapeDtypeStruct(x.shape, x.dtype) for x in leaves]
        checks = [export.DisabledSafetyCheck.custom_call(_TRITON_CALL)]
        exported = export.export(jax.jit(flat), disabled_checks=checks)(*shapes)
        return cls(exported, in_tree, trees["out"])

    @property
    def out_shapes(self):
        """The program's outputs as a pytree of `jax.ShapeDtypeStruct`."""
        shapes = [jax.ShapeDtypeStruct(a.shape, a.dtype) for a in self.exported.out_avals]
        return jax.tree.unflatten(self.out_tree, shapes)

    def lower(self, donate: bool = False) -> jax.stages.Lowered:
        """The program jitted (donating every input if `donate`) and lowered: no tracing."""
        donated = tuple(range(len(self.exported.in_avals))) if donate else ()
        return jax.jit(self.exported.call, donate_argnums=donated).lower(*self.exported.in_avals)

    def serialize(self) -> bytes:
        """The bytes `deserialize` reads: the pickled pytree structures, then the export."""
        trees = pickle.dumps((self.in_tree, self.out_tree))
        return len(trees).to_bytes(8, "little") + trees + bytes(self.exported.serialize())

    @classmethod
    def deserialize(cls, blob: bytes) -> StoredProgram:
        """The program `serialize` wrote."""
        size = int.from_bytes(blob[:8], "little")
        in_tree, out_tree = pickle.loads(blob[8 : 8 + size])
        return cls(export.deserialize(bytearray(blob[8 + size :])), in_tree, out_tree)


class CompiledProgram:
    """A compiled flat program called with the pytrees it was traced for."""

    def __init__(self, program: StoredProgram, compiled: jax.stages.Compiled):
        self._in_tree, self._out_tree, self._compiled = program.in_tree, program.out_tree, compiled

    def __call__(self, *args):
        leaves, in_tree = jax.tree.flatten(args)
        if in_tree != self._in_tree:
            raise TypeError(f"the program was traced for {self._in_tree}, called with {in_tree}")
        return jax.tree.unflatten(self._out_tree, self._compiled(*leaves))


class ProgramStore:
    """Stored programs in one folder, under keys made from a fingerprint of what traced them."""

    def __init__(self, directory: str | os.PathLike, fingerprint: str):
        self.directory = pathlib.Path(directory)
        self.fingerprint = fingerprint
        self.loaded: list[str] = []
        """The programs `get_or_trace` loaded rather than traced, in order."""

    @classmethod
    def beside_compile_cache(cls, config, devices) -> ProgramStore | None:
        """The store in the `programs` folder of JAX's compile cache, None when the cache is off
        (a stored program would still compile every time)."""
        cache = compile_cache_dir()
        return None if not cache else cls.for_config(pathlib.Path(cache) / "programs", config, devices)

    @classmethod
    def for_config(cls, directory: str | os.PathLike, config, devices) -> ProgramStore:
        """A store whose keys cover `config` (its repr), `devices` and `trace_fingerprint()`."""
        devices = list(devices)
        kinds = sorted({d.device_kind for d in devices})
        platforms = sorted({d.platform for d in devices})
        parts = [trace_fingerprint(), repr(config), f"{platforms} {kinds} x{len(devices)}"]
        return cls(directory, _digest("\n".join(parts).encode()))

    def path(self, name: str) -> pathlib.Path:
        """Where the program `name` is stored."""
        return self.directory / f"{name}-{_digest(f'{self.fingerprint} {name}'.encode())[:32]}{SUFFIX}"

    def load(self, name: str) -> StoredProgram | None:
        """The stored program `name`, or None: not stored, or not readable (with a warning)."""
        path = self.path(name)
        try:
            return StoredProgram.deserialize(path.read_bytes())
        except FileNotFoundError:
            return None
        except Exception as error:  # a truncated or foreign file: trace again
            warnings.warn(f"program store: cannot read {path} ({error}); tracing it again", stacklevel=2)
            return None

    def save(self, name: str, program: StoredProgram) -> None:
        """Writes `program` atomically (a reader sees the old entry or the new, never half)."""
        self.directory.mkdir(parents=True, exist_ok=True)
        path = self.path(name)
        partial = path.with_suffix(f".{os.getpid()}.partial")
        partial.write_bytes(program.serialize())
        os.replace(partial, path)

    def get_or_trace(self, name: str, trace: Callable[[], StoredProgram]) -> tuple[StoredProgram, bool]:
        """The stored program `name`, or `trace()` stored now; and whether it was stored."""
        program = self.load(name)
        if program is not None:
            self.loaded.append(name)
            return program, True
        program = trace()
        try:
            self.save(name, program)
        except OSError as error:  # a full disk or a read-only folder: the run goes on traced
            warnings.warn(f"program store: cannot write {self.path(name)} ({error.strerror})", stacklevel=2)
        return program, False


@functools.cache
def trace_fingerprint() -> str:
    """A digest of the code and libraries that trace the programs, the backend's and XLA's flags."""
    digest = hashlib.sha256()
    for package in PACKAGES:
        root = pathlib.Path(__import__(package).__file__).parent
        for path in sorted(p for p in root.rglob("*") if p.is_file() and "__pycache__" not in p.parts):
            digest.update(f"{package}/{path.relative_to(root).as_posix()}\n".encode())
            digest.update(path.read_bytes())
    for library in LIBRARIES:
        try:
            version = importlib.metadata.version(library)
        except importlib.metadata.PackageNotFoundError:
            version = "-"
        digest.update(f"{library}=={version}\n".encode())
    digest.update(f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')}\n".encode())
    digest.update(f"x64={jax.config.jax_enable_x64} {jax.config.jax_default_matmul_precision}\n".encode())
    return digest.hexdigest()


def compile_cache_dir() -> str | None:
    """JAX's persistent compile cache folder, None when it is off."""
    return jax.config.jax_compilation_cache_dir or None


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()
