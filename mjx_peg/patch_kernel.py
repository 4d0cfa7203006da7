"""The observation frame in patches as one Pallas kernel per frame (GPU, through Triton).

`Renderer.frame` in patches, as XLA ops, sends each patch's samples through memory several
times: the rays gathered, the hits written, read back to composite, shade and average. This
kernel keeps a pixel's samples in registers: for each output pixel of a patch, it reads its
supersamples' rays and the static layer there, tests them against the moving geoms,
composites, shades, averages and rounds, and writes only the uint8 pixel, into a copy of the
static geoms' frame. The rules are `Renderer._patched_frame`'s, so the pixels are the same up
to float rounding (the two compilers may round a few operations differently); the pure-JAX
renderer stays the reference, and `interpret=True` runs the kernel anywhere.

A patch's pixels are drawn in chunks, one pixel per GPU thread (a power of two of them, as
Triton's vectors need; past the patch's last pixel, lanes repeat it, so every store writes a
pixel's own value), and a pixel's supersamples in a loop. Another body tree's geoms are tested
inside its own patch only, as in `Renderer._patched_frame`, and only when the two patches
overlap.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as plgpu

from mjx_peg.renderer import RAY_HITS, Renderer, lit, to_local


def _round_half_even(x):
    """jnp.round for x >= 0 (Triton has no rounding op): ties go to the even integer."""
    whole = jnp.floor(x)
    fraction = x - whole
    odd = whole - 2.0 * jnp.floor(0.5 * whole) == 1.0
    return whole + jnp.where((fraction > 0.5) | ((fraction == 0.5) & odd), 1.0, 0.0)


class PatchKernel:
    """`Renderer.frame` of a renderer in patches, drawn by one Pallas kernel per frame.

    Has `frame`'s signature and output, so `PegTransferEnv.with_observation_renderer` takes
    it; safe under `jit` and `vmap` (each frame of a batch is one program of the kernel's grid).
    """

    def __init__(self, renderer: Renderer, *, interpret: bool | None = None, num_warps: int = 4):
        """Args:
        renderer: a renderer in patches (`Renderer.with_patches`; the training env's
            `observation_renderer`).
        interpret: run the kernel through Pallas's interpreter (any backend, slow); None:
            unless JAX's default backend is a GPU.
        num_warps: Triton warps per program (per frame).
        """
        if renderer.patches is None:
            raise ValueError("PatchKernel: the renderer must draw in patches (Renderer.with_patches)")
        if num_warps < 1 or num_warps & (num_warps - 1):
            raise ValueError(f"PatchKernel: num_warps must be a power of two, got {num_warps}")
        self.renderer = renderer
        self.config = renderer.config
        n, s = self.config.image_size, self.config.supersample

        # Sample (row * s + a, col * s + b) of output pixel (row, col) at [..., a * s + b, row, col]:
        # neighbouring lanes (pixels of a row) read neighbouring values.
        def by_sample(x):
            return np.ascontiguousarray(x.reshape(n, s, n, s, -1).transpose(4, 1, 3, 0, 2).reshape(-1, s * s, n, n))

        self._directions = by_sample(renderer.directions)
        depth, shade = renderer.static_samples
        self._static_depth, self._static_shade = by_sample(depth)[0], by_sample(shade)[0]
        self._chunk = 32 * num_warps  # pixels drawn at once: one per thread
        albedo = renderer.albedo
        # Each tree's geoms in its patch's order of groups, as Renderer._patched_frame tests them.
        self._trees = tuple(
            tuple(
                (int(geom), group.kind, [float(x) for x in size], float(albedo[geom]))
                for group in patch.groups
                for geom, size in zip(group.ids, group.sizes, strict=True)
            )
            for patch in renderer.patches
        )
        self._geom_ids = np.array([geom for tree in self._trees for geom, _, _, _ in tree], np.int32)
        self._origin = [float(x) for x in renderer.origin]
        self._call = pl.pallas_call(
            self._kernel,
            out_shape=jax.ShapeDtypeStruct((n, n), jnp.uint8),
            input_output_aliases={5: 0},
            interpret=jax.default_backend() != "gpu" if interpret is None else interpret,
            compiler_params=plgpu.CompilerParams(num_warps=num_warps, num_stages=1),
            name="patched_frame",
        )

    def frame(self, geom_xpos, geom_xmat) -> jax.Array:
        """The observation frame, (image_size, image_size) uint8, as `Renderer.frame` draws it."""
        starts, _ = self.renderer.patch_starts(geom_xpos, geom_xmat)
        ids = self._geom_ids
        poses = jnp.concatenate([geom_xpos[ids], geom_xmat[ids].reshape(len(ids), 9)], axis=1)
        return self._call(
            poses.astype(jnp.float32),
            starts,
            jnp.asarray(self._directions),
            jnp.asarray(self._static_depth),
            jnp.asarray(self._static_shade),
            jnp.asarray(self.renderer.static_frame),
        )

    def _kernel(self, poses_ref, starts_ref, directions_ref, depth_ref, shade_ref, static_frame_ref, frame_ref):
        del static_frame_ref  # aliased with frame_ref: the static frame, which the patches overwrite
        s = self.config.supersample
        patches = self.renderer.patches
        starts = [(starts_ref[p, 0], starts_ref[p, 1]) for p in range(len(patches))]
        tests, row = [], 0  # per tree: (kind, size, albedo, origin in the geom's frame, rotation)
        for tree in self._trees:
            tree_tests = []
            for _, kind, size, albedo in tree:
                pos = [poses_ref[row, k] for k in range(3)]
                rot = [[poses_ref[row, 3 + 3 * j + k] for k in range(3)] for j in range(3)]
                origin = to_local([self._origin[k] - pos[k] for k in range(3)], rot)
                tree_tests.append((kind, size, albedo, origin, rot))
                row += 1
            tests.append(tree_tests)
        ends = [(r + patch.rows, c + patch.cols) for (r, c), patch in zip(starts, patches, strict=True)]

        for p, patch in enumerate(patches):
            pixels = patch.rows * patch.cols
            overlaps = {
                q: (starts[q][0] < ends[p][0])
                & (starts[p][0] < ends[q][0])
                & (starts[q][1] < ends[p][1])
                & (starts[p][1] < ends[q][1])
                for q in range(len(patches))
                if q != p
            }

            def draw_chunk(chunk, carry, p=p, patch=patch, pixels=pixels, overlaps=overlaps):
                # One pixel per lane; past the patch's last pixel, lanes repeat it.
                lane = jnp.minimum(chunk * self._chunk + jax.lax.iota(jnp.int32, self._chunk), pixels - 1)
                rows = starts[p][0] + jax.lax.div(lane, patch.cols)
                cols = starts[p][1] + jax.lax.rem(lane, patch.cols)
                inside = {
                    q: (rows >= starts[q][0]) & (rows < ends[q][0]) & (cols >= starts[q][1]) & (cols < ends[q][1])
                    for q in overlaps
                }

                def add_sample(sample, total):
                    d_world = [directions_ref[k, sample, rows, cols] for k in range(3)]
                    nearest = (depth_ref[sample, rows, cols], shade_ref[sample, rows, cols])
                    for q, tree_tests in enumerate(tests):
                        if q == p:
                            nearest = _nearest(tree_tests, d_world, nearest, None)
                        else:
                            nearest = jax.lax.cond(
                                overlaps[q],
                                lambda near, tt=tree_tests, m=inside[q]: _nearest(tt, d_world, near, m),
                                lambda near: near,
                                nearest,
                            )
                    return total + nearest[1]

                total = jax.lax.fori_loop(0, s * s, add_sample, jnp.zeros(rows.shape, jnp.float32))
                gray = jnp.clip(total / float(s * s), 0.0, 1.0) * 255.0
                frame_ref[rows, cols] = _round_half_even(gray).astype(jnp.uint8)
                return carry

            jax.lax.fori_loop(0, -(-pixels // self._chunk), draw_chunk, 0)


def _nearest(tree_tests, d_world, nearest, inside):
    """(depth, shade) of the nearer of `nearest` and the tree's geoms along the lanes' rays;
    a geom replaces the hit so far only if strictly nearer. `inside`: where the tree is drawn
    (None: everywhere)."""
    depth, shade = nearest
    for kind, size, albedo, origin, rot in tree_tests:
        t, cos = RAY_HITS[kind](origin, to_local(d_world, rot), size)
        if inside is not None:
            t = jnp.where(inside, t, jnp.inf)
        nearer = t < depth
        depth = jnp.where(nearer, t, depth)
        shade = jnp.where(nearer, lit(albedo, cos), shade)
    return depth, shade
