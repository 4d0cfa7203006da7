"""`mjx-peg bench env`: env-steps/s of the full env step, against MJX's own ray caster.

    mjx-peg bench env [--num-envs N [N ...]] [--steps K] [--repeats R] [--json PATH]

`bench env` times the batched env step (physics substeps or kinematics + render + frame-stack
push), jitted and vmapped, at several batch sizes, and in the same run the same step with our
renderer drawn another way: in per-geom windows (`windowed`, the renderer before patches),
casting every ray (`full-cast`), or by `jax.vmap(mjx.ray)` over the same observation rays
(MJX's own ray caster, the baseline). At each batch size both steps are compiled (compile time reported on
its own) and called once, then timed in R rounds of K calls, the rounds alternating between
the two, with `jax.block_until_ready` after each call. env-steps/s = N * K / seconds of the
best round (the median round is reported too): on a shared machine the best round is the
one least disturbed by other work. Then the renderers alone (`jax.vmap(env.render)` on one
batch of physics states) are timed the same way, to separate the cost of ray casting from the
physics, and XLA's cost analysis of each compiled render (bytes and FLOP per frame) is set
against the device's measured ceilings (`benchmarks.roofline`): the roofline.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import os
import pathlib
import statistics
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from benchmarks.host import cpu_model, package_version
from benchmarks.roofline import cost_per_call, measure_ceilings, roofline
from mjx_peg.config import INSTRUMENTS, EnvConfig
from mjx_peg.env import PegTransferEnv, State, make_env
from mjx_peg.patch_kernel import PatchKernel
from mjx_peg.renderer import geom_poses
from mjx_peg.usage import ArgumentParser, UsageError

OURS = "pure-jax"
KERNEL = "pallas"
WINDOWED = "windowed"
FULL_CAST = "full-cast"
BASELINE = "mjx.ray"
RENDERERS = (OURS, KERNEL, WINDOWED, FULL_CAST, BASELINE)
_VISIBLE_GROUPS = (1, 1, 1, 0, 0, 0)  # geom groups 0, 1, 2: what our renderer draws

# Defaults per backend: the CPU run stays within about two minutes on two cores (a compile
# of the env step takes 15-40 s there, and each N compiles the step twice).
_DEFAULT_NUM_ENVS = {"cpu": (1, 16)}
_DEFAULT_NUM_ENVS_ACCELERATOR = (256, 1024, 4096)
_DEFAULT_STEPS = {"cpu": 10}
_DEFAULT_STEPS_ACCELERATOR = 100


@dataclasses.dataclass(frozen=True)
class EnvBenchArgs:
    """Arguments of `mjx-peg bench env`."""

    num_envs: tuple[int, ...] | None = None
    """Batch sizes to time; by default (1, 16) on CPU and (256, 1024, 4096) elsewhere."""
    steps: int | None = None
    """Timed calls of the batched step per configuration; by default 10 on CPU, 100 elsewhere."""
    repeats: int = 3
    """Timed rounds of `steps` calls each, alternating between the renderers; the best counts."""
    json_path: str | None = None
    """Also write the results to this JSON file."""
    renderers: tuple[str, ...] = RENDERERS
    """Which steps to time: ours (patches), ours in patches as one Pallas kernel per frame
    (interpreted where the backend is not a GPU), ours in per-geom windows, ours casting every
    ray at every geom, mjx.ray."""
    instrument: str = EnvConfig.instrument
    """How the env moves the instrument (`EnvConfig.instrument`): "servo" or "kinematic"."""

    def __post_init__(self):
        unknown = sorted(set(self.renderers) - set(RENDERERS))
        if unknown or not self.renderers:
            raise ValueError(f"renderers: choose from {', '.join(RENDERERS)}, got {list(self.renderers)}")
        if self.num_envs is not None and (not self.num_envs or min(self.num_envs) < 1):
            raise ValueError(f"num_envs: must be positive integers, got {list(self.num_envs)}")
        if self.steps is not None and self.steps < 1:
            raise ValueError(f"steps: must be at least 1, got {self.steps}")
        if self.repeats < 1:
            raise ValueError(f"repeats: must be at least 1, got {self.repeats}")
        if self.instrument not in INSTRUMENTS:
            raise ValueError(f"instrument: choose one of {', '.join(INSTRUMENTS)}, got {self.instrument!r}")


def _parse_env_args(argv: list[str]) -> EnvBenchArgs:
    parser = ArgumentParser(prog="mjx-peg bench env", description="Env-steps/s of the batched env step.")
    parser.add_argument("--num-envs", type=int, nargs="+", help="batch sizes (default: 1 16 on CPU)")
    parser.add_argument("--steps", type=int, help="timed calls per batch size (default: 10 on CPU)")
    parser.add_argument("--repeats", type=int, default=3, help="timed rounds per batch size; the best counts")
    parser.add_argument("--json", dest="json_path", metavar="PATH", help="write the results to PATH")
    parser.add_argument("--renderers", nargs="+", default=list(RENDERERS), help=f"of {' '.join(RENDERERS)} (all)")
    parser.add_argument(
        "--instrument", default=EnvConfig.instrument, help=f"of {' '.join(INSTRUMENTS)} ({EnvConfig.instrument})"
    )
    ns = parser.parse_args(argv)
    try:
        return EnvBenchArgs(
            num_envs=None if ns.num_envs is None else tuple(ns.num_envs),
            steps=ns.steps,
            repeats=ns.repeats,
            json_path=ns.json_path,
            renderers=tuple(ns.renderers),
            instrument=ns.instrument,
        )
    except ValueError as error:
        raise UsageError(str(error)) from error


# --------------------------------------------------------------------------------------
# The baseline renderer: MJX's ray caster over our observation rays
# --------------------------------------------------------------------------------------
def mjx_ray_cast(env: PegTransferEnv, data: mjx.Data) -> tuple[jax.Array, jax.Array]:
    """`jax.vmap(mjx.ray)` over the observation's rays: (P,) geom id (-1: none), (P,) distance."""
    renderer = env.renderer
    origin = jnp.asarray(renderer.origin)  # (3,)
    directions = jnp.asarray(renderer.directions)  # (P, 3)

    def one_ray(direction):
        dist, geom_id = mjx.ray(
            env.mjx_model, data, origin, direction, geomgroup=_VISIBLE_GROUPS, flg_static=True, bodyexclude=-1
        )
        return geom_id, dist

    return jax.vmap(one_ray)(directions)


class MjxRayRenderer:
    """An observation renderer whose rays are cast by `mjx.ray`, shaded flat with the geoms' gray albedo.

    The shading is our renderer's for a face-on surface (mjx.ray returns no normal); the
    frame pipeline (supersample average, uint8) is ours, so only the ray casting differs.
    """

    def __init__(self, env: PegTransferEnv):
        self.env = env

    def frame(self, geom_xpos, geom_xmat) -> jax.Array:
        """The observation frame of these geom poses, (image_size, image_size) uint8 (`Renderer.frame`)."""
        env, cfg = self.env, self.env.config.render
        data = env.base_data.replace(geom_xpos=geom_xpos, geom_xmat=geom_xmat)  # all mjx.ray reads
        geom_id, _ = mjx_ray_cast(env, data)
        shade = env.renderer.shade(geom_id, jnp.ones(geom_id.shape))
        s, n = cfg.supersample, cfg.image_size
        image = shade.reshape(n, s, n, s).mean(axis=(1, 3))
        return jnp.round(jnp.clip(image, 0.0, 1.0) * 255.0).astype(jnp.uint8)


def mjx_ray_env(env: PegTransferEnv) -> PegTransferEnv:
    """`env` observed through `mjx.ray` (`MjxRayRenderer`)."""
    return env.with_observation_renderer(MjxRayRenderer(env))


def windowed_env(env: PegTransferEnv) -> PegTransferEnv:
    """`env` whose frames cast each moving geom in its own window of samples (the renderer before
    patches), the windows fitted over the env's reachable poses."""
    renderer = env.renderer
    return env.with_observation_renderer(renderer.with_windows(renderer.fit_windows(*env.reachable_geom_poses())))


def kernel_env(env: PegTransferEnv) -> PegTransferEnv:
    """`env` whose frames are drawn by `PatchKernel` (its patches, one Pallas kernel per frame;
    through Pallas's interpreter unless the backend is a GPU)."""
    return env.with_observation_renderer(PatchKernel(env.observation_renderer))


def full_cast_env(env: PegTransferEnv) -> PegTransferEnv:
    """`env` whose frames cast every observation ray at every moving geom (no windows)."""
    return env.with_observation_renderer(env.renderer)


def ray_agreement(env: PegTransferEnv, data: mjx.Data) -> dict:
    """How often mjx.ray and our renderer hit the same geom on one env's observation rays."""
    ours = jax.jit(lambda d: env.renderer.observation_layer(*geom_poses(d))[0])(data)
    theirs = jax.jit(lambda d: mjx_ray_cast(env, d)[0])(data)
    ours, theirs = np.asarray(ours), np.asarray(theirs)
    missed = sorted(set(ours[ours >= 0].tolist()) - set(theirs[theirs >= 0].tolist()))
    return {
        "geom_id_fraction": float(np.mean(ours == theirs)),
        "geoms_only_ours_hit": [
            mujoco.mj_id2name(env.mj_model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"#{g}" for g in missed
        ],
    }


# --------------------------------------------------------------------------------------
# Timing
# --------------------------------------------------------------------------------------
@dataclasses.dataclass
class _Run:
    """One renderer at one batch size, compiled: its step, its states and its timings so far."""

    step: Callable[[State, jax.Array], State]
    states: State
    actions: list[jax.Array]
    """(num_envs,) int32 per timed call, made before timing."""
    compile_s: float
    round_s: list[float] = dataclasses.field(default_factory=list)
    call_s: list[float] = dataclasses.field(default_factory=list)


def compile_env_step(env: PegTransferEnv, num_envs: int, steps: int, seed: int = 0) -> _Run:
    """Compiles the batched step (timed on its own) and calls it once on finished episodes
    (`batch_finished`): every env resets, and no reset is compiled. The stepped and reset
    branches are both computed on every step, so the timing does not depend on it."""
    key_states, key_actions = jax.random.split(jax.random.key(seed))
    states = env.batch_finished(key_states, num_envs)
    actions = jax.random.randint(key_actions, (steps, num_envs), 0, env.num_actions, jnp.int32)
    actions = [actions[k] for k in range(steps)]
    donate = () if jax.default_backend() == "cpu" else (0,)  # CPU ignores donation, with a warning
    start = time.perf_counter()
    step = jax.jit(jax.vmap(env.step), donate_argnums=donate).lower(states, actions[0]).compile()
    compile_s = time.perf_counter() - start
    states = jax.block_until_ready(step(states, actions[0]))
    return _Run(step, states, actions, compile_s)


def time_round(run: _Run) -> None:
    """Times one round: a call of the step per action, blocking after each."""
    total = 0.0
    for action in run.actions:
        start = time.perf_counter()
        run.states = jax.block_until_ready(run.step(run.states, action))
        elapsed = time.perf_counter() - start
        run.call_s.append(elapsed)
        total += elapsed
    run.round_s.append(total)


@dataclasses.dataclass
class _RenderRun:
    """One renderer alone (the batched frame of fixed data), compiled, and its timings so far."""

    render: Callable[[mjx.Data], jax.Array]
    data: mjx.Data
    compile_s: float
    cost: dict
    round_s: list[float] = dataclasses.field(default_factory=list)
    call_s: list[float] = dataclasses.field(default_factory=list)


def compile_render(env: PegTransferEnv, data: mjx.Data) -> _RenderRun:
    """Compiles `jax.vmap(env.render)` for a batch of data and calls it once."""
    start = time.perf_counter()
    render = jax.jit(jax.vmap(env.render)).lower(data).compile()
    compile_s = time.perf_counter() - start
    jax.block_until_ready(render(data))
    return _RenderRun(render, data, compile_s, cost_per_call(render))


def time_render_round(run: _RenderRun, calls: int) -> None:
    """Times one round of `calls` renders, blocking after each."""
    total = 0.0
    for _ in range(calls):
        start = time.perf_counter()
        jax.block_until_ready(run.render(run.data))
        elapsed = time.perf_counter() - start
        run.call_s.append(elapsed)
        total += elapsed
    run.round_s.append(total)


def _render_figures(run: _RenderRun, num_envs: int, calls: int) -> dict:
    best = min(run.round_s)
    return {
        "compile_s": run.compile_s,
        "seconds": best,
        "frames_per_s": num_envs * calls / best,
        "median_ms_per_call": 1e3 * statistics.median(run.call_s),
        "round_seconds": run.round_s,
        "bytes_per_frame": run.cost["bytes"] / num_envs,
        "flop_per_frame": run.cost["flop"] / num_envs,
    }


def _figures(run: _Run, num_envs: int) -> dict:
    steps = len(run.actions)
    best, median = min(run.round_s), statistics.median(run.round_s)
    return {
        "num_envs": num_envs,
        "steps": steps,
        "repeats": len(run.round_s),
        "compile_s": run.compile_s,
        "seconds": best,
        "steps_per_s": num_envs * steps / best,
        "steps_per_s_median": num_envs * steps / median,
        "median_ms_per_step": 1e3 * statistics.median(run.call_s),
        "round_seconds": run.round_s,
    }


def run_env_bench(args: EnvBenchArgs, config: EnvConfig = EnvConfig(), log=print) -> dict:
    """Times our env step and the mjx.ray baseline at each batch size; returns the report."""
    backend = jax.default_backend()
    num_envs = args.num_envs or _DEFAULT_NUM_ENVS.get(backend, _DEFAULT_NUM_ENVS_ACCELERATOR)
    steps = args.steps or _DEFAULT_STEPS.get(backend, _DEFAULT_STEPS_ACCELERATOR)
    env = make_env(config)
    builders = {
        OURS: lambda e: e,
        KERNEL: kernel_env,
        WINDOWED: windowed_env,
        FULL_CAST: full_cast_env,
        BASELINE: mjx_ray_env,
    }
    variants = {name: builders[name](env) for name in RENDERERS if name in args.renderers}
    rc = config.render
    report = {
        "benchmark": "env",
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "backend": backend,
        "device_kind": jax.devices()[0].device_kind,
        "device_count": jax.device_count(),
        "host_cpu": cpu_model(),
        "host_cores": os.cpu_count(),
        "versions": {"jax": jax.__version__, "mujoco": mujoco.__version__, "mujoco-mjx": package_version("mujoco-mjx")},
        "env": {
            "layout": config.layout,
            "instrument": config.instrument,
            "substeps": config.substeps,
            "contacts": config.contacts,
            "image_size": rc.image_size,
            "supersample": rc.supersample,
            "rays_per_env": int(env.renderer.directions.shape[0]),
            "patch_ray_tests_per_env": patch_ray_tests(env),
            "frame_stack": rc.frame_stack,
        },
        "steps": steps,
        "results": [],
        "agreement": None,
        "frames_equal_full_cast": None,
        "kernel_parity": None,
        "ceilings": None,
    }
    log(
        f"bench env: backend {backend}, device {report['device_kind']}\n"
        f"  host {report['host_cpu']}; {steps} steps a round, instrument {config.instrument}"
    )
    report["ceilings"] = measure_ceilings()
    ceilings = report["ceilings"]
    log(
        f"  device ceilings: {ceilings['bytes_per_s'] / 1e9:,.0f} GB/s (copy), "
        f"{ceilings['flop_per_s'] / 1e9:,.0f} GFLOP/s (float32 multiply-adds)"
    )
    for n in num_envs:
        runs: dict[str, _Run] = {}
        for name, variant in variants.items():
            log(f"  {name:<9} N={n:<6} compiling ...", end="", flush=True)
            try:
                runs[name] = compile_env_step(variant, n, steps)
            except Exception as error:  # e.g. out of device memory: record it, go on
                message = f"{type(error).__name__}: {error}"[:500]
                report["results"].append({"renderer": name, "num_envs": n, "steps": steps, "error": message})
                log(f" failed: {message[:200]}")
            else:
                log(f" {runs[name].compile_s:.1f} s")
        # Rounds alternate between the renderers, so a burst of other load hits both alike.
        for _ in range(args.repeats):
            for run in runs.values():
                time_round(run)
        # The renderers alone, on the same batch of data.
        renders: dict[str, _RenderRun] = {}
        if runs:
            reached = env.physics(next(iter(runs.values())).states)  # the poses the first step reached
            try:
                for name in runs:
                    renders[name] = compile_render(variants[name], reached)
                for _ in range(args.repeats):
                    for run in renders.values():
                        time_render_round(run, steps)
            except Exception as error:  # the step's figures stand without these
                renders = {}
                log(f"  N={n}: timing the renderers alone failed: {type(error).__name__}: {str(error)[:200]}")
        for name, run in runs.items():
            figures = _figures(run, n)
            if name in renders:
                figures["render_only"] = _render_figures(renders[name], n, steps)
                # XLA's cost analysis does not see inside a Pallas kernel: no roofline for it.
                counted = name != KERNEL
                figures["render_only"]["roofline"] = roofline(figures["render_only"], ceilings) if counted else None
            report["results"].append({"renderer": name, **figures})
            render_ms = figures.get("render_only", {}).get("median_ms_per_call", float("nan"))
            log(
                f"  {name:<9} N={n:<6} {figures['steps_per_s']:,.0f} env-steps/s (best of {args.repeats});"
                f" render {render_ms:.2f} ms"
            )
        if report["agreement"] is None and runs:
            report["agreement"] = ray_agreement(env, jax.tree.map(lambda x: x[0], reached))
            # The full cast of every ray at every geom needs ~1 MB a frame: a sample of the states.
            sample = jax.tree.map(lambda x: x[:PARITY_STATES], reached)
            report["frames_equal_full_cast"] = frames_equal_full_cast(env, sample)
            if KERNEL in variants:
                report["kernel_parity"] = kernel_parity(env, variants[KERNEL], sample)
        del runs, renders
    return report


PARITY_STATES = 4096
"""The most reached states whose frames the renderers' parity checks compare (the first N's)."""


def patch_ray_tests(env: PegTransferEnv) -> int | None:
    """Ray-geom tests per frame of the env's observation renderer in patches (each body tree's
    geoms in its patch's samples); None if it draws no patches."""
    renderer = env.observation_renderer
    patches = getattr(renderer, "patches", None)
    if not patches:
        return None
    return sum(p.rows * p.cols * len(p.geoms) for p in patches) * renderer.config.supersample**2


def frames_equal_full_cast(env: PegTransferEnv, data: mjx.Data) -> float:
    """The fraction of a batch of states whose observation frame (the env's renderer) equals
    the full cast's, pixel for pixel, on this device."""
    ours = jax.jit(jax.vmap(env.render))(data)
    full = jax.jit(jax.vmap(lambda d: env.renderer.frame(*geom_poses(d))))(data)
    return float(np.mean(np.all(np.asarray(ours) == np.asarray(full), axis=(1, 2))))


def kernel_parity(env: PegTransferEnv, kernel_env: PegTransferEnv, data: mjx.Data) -> dict:
    """How the kernel's frames of a batch of states compare with the pure-JAX renderer's, on
    this device: the fraction of frames equal pixel for pixel, of pixels that differ, and the
    largest difference in gray levels."""
    ours = np.asarray(jax.jit(jax.vmap(env.render))(data), np.int16)
    kernel = np.asarray(jax.jit(jax.vmap(kernel_env.render))(data), np.int16)
    diff = np.abs(kernel - ours)
    return {
        "frames": int(diff.shape[0]),
        "frames_equal": float(np.mean(np.all(diff == 0, axis=(1, 2)))),
        "pixels_differ": float(np.mean(diff > 0)),
        "max_gray_difference": int(diff.max(initial=0)),
    }


def format_table(report: dict) -> str:
    """The report's results as a plain-text table."""
    rows = [
        (
            "renderer",
            "N",
            "compile",
            "ms/step",
            "env-steps/s",
            f"vs {BASELINE}",
            "render",
            "roof",
        )
    ]
    by_key = {(r["renderer"], r["num_envs"]): r for r in report["results"]}
    for r in report["results"]:
        if "error" in r:
            rows.append((r["renderer"], str(r["num_envs"]), "-", "-", "failed", "", "-", "-"))
            continue
        base = by_key.get((BASELINE, r["num_envs"]), {})
        ratio = f"{r['steps_per_s'] / base['steps_per_s']:.2f}x" if "steps_per_s" in base else ""
        rows.append(
            (
                r["renderer"],
                str(r["num_envs"]),
                f"{r['compile_s']:.1f}",
                f"{r['median_ms_per_step']:.2f}",
                f"{r['steps_per_s']:,.0f}",
                ratio if r["renderer"] != BASELINE else "",
                f"{r['render_only']['median_ms_per_call']:.2f}" if "render_only" in r else "-",
                f"{100 * r['render_only']['roofline']['fraction']:.0f}%"
                if r.get("render_only", {}).get("roofline")
                else "-",
            )
        )
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    lines = [
        "  ".join(cell.rjust(w) if i else cell.ljust(w) for i, (cell, w) in enumerate(zip(row, widths, strict=True)))
        for row in rows
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    lines.append("compile: s; env-steps/s: the best round's (the median round's is in the JSON)")
    lines.append("ms/step, render: median ms of one batched call (the step; the renderer alone)")
    lines.append("roof: the renderer's frames/s over its roofline bound (XLA's bytes, FLOP)")
    if any(r["renderer"] == KERNEL for r in report["results"]):
        lines.append(f"  {KERNEL}: none (XLA's cost analysis does not see inside the kernel)")
    for r in report["results"]:
        roof = r.get("render_only", {}).get("roofline")
        if roof and r["num_envs"] == max(x["num_envs"] for x in report["results"]):
            lines.append(
                f"  {r['renderer']}: {r['render_only']['bytes_per_frame'] / 1e3:,.0f} kB, "
                f"{r['render_only']['flop_per_frame'] / 1e3:,.0f} kFLOP a frame; {roof['bound']}-bound "
                f"at {roof['bound_frames_per_s']:,.0f} frames/s"
            )
    if report.get("frames_equal_full_cast") is not None:
        lines.append(f"frames equal to the full cast's: {100 * report['frames_equal_full_cast']:.1f}%")
    parity = report.get("kernel_parity")
    if parity is not None:
        lines.append(
            f"{KERNEL} frames equal to {OURS}'s: {100 * parity['frames_equal']:.1f}% of {parity['frames']}"
            f" ({100 * parity['pixels_differ']:.3f}% of pixels differ, by at most {parity['max_gray_difference']})"
        )
    agreement = report.get("agreement")
    if agreement:
        missed = ", ".join(agreement["geoms_only_ours_hit"]) or "none"
        lines.append(f"rays where {BASELINE} hits the same geom as ours: {100 * agreement['geom_id_fraction']:.1f}%")
        lines.append(f"  (geoms only ours hit: {missed})")
    return "\n".join(lines)


def env_main(argv: list[str]) -> int:
    """`mjx-peg bench env [--num-envs N ...] [--steps K] [--repeats R] [--json PATH]`."""
    args = _parse_env_args(argv)
    json_path = pathlib.Path(args.json_path) if args.json_path else None
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)  # fail before the long part
    report = run_env_bench(args, EnvConfig(instrument=args.instrument))
    print(format_table(report))
    if json_path is not None:
        json_path.write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {json_path}")
    return 1 if any("error" in r for r in report["results"]) else 0
