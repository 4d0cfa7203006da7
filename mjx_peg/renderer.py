"""A pure-JAX ray caster for the scene's primitive geoms, and the observation pipeline.

The renderer is a function of the scene's static geometry (types, sizes, colours, the fixed
camera) and of the geoms' world poses (`geom_xpos`, `geom_xmat`), so it renders an
`mjx.Data` during training and a `mujoco.MjData` in the interactive runtime, and the policy
sees the same pixels in both. It supports the geom types the scene uses: boxes, cylinders and
spheres, in the geom groups MuJoCo shows by default (0, 1, 2).

Pipeline: camera -> region of interest -> grayscale -> resize -> uint8. The ROI is sampled at
`image_size * supersample` points per side and each block of `supersample**2` samples is
averaged; with an ROI of `image_size * supersample` frame pixels this is exactly rendering the
full frame, clipping it and resizing it with an area filter.

Moving geoms can be cast in windows: when each one's silhouette is known to fit a fixed
number of ROI samples (`fit_windows`, over the poses the caller can reach), its rays are cast
only inside a window placed at its projected bounding box, instead of all ROI samples. The
pixels are the same as the full cast's; the work per frame scales with the geoms' screen area.

Moving geoms can also be drawn in patches (`fit_patches`, the training env's default): one
window of whole output pixels per moving body tree (the tool, the ring). Each tree's geoms are
cast in its own patch only; each patch is then composited by depth with the static layer and
with the other trees' hits where their patches overlap, shaded and averaged, and written into
the static geoms' frame (computed once). Overlapping patches hold the same pixels where they
overlap, so the order of the writes does not matter, and nothing but the patches' samples and
the uint8 frame is read or written per frame. `mjx_peg.patch_kernel` draws the same patches as
one GPU kernel per frame.
"""

from __future__ import annotations

import copy
import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_peg.config import RenderConfig

_VISIBLE_GROUPS = 3  # MuJoCo shows geom groups 0, 1 and 2 by default
_AMBIENT, _DIFFUSE = 0.3, 0.7  # headlight shading
_EPS = 1e-9
_SUPPORTED = {
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
}


def geom_poses(data) -> tuple[jax.Array, jax.Array]:
    """World positions (ngeom, 3) and rotations (ngeom, 3, 3) of an mjx.Data or MjData."""
    xpos = jnp.asarray(data.geom_xpos)
    return xpos, jnp.asarray(data.geom_xmat).reshape((*xpos.shape[:-1], 3, 3))


def _fixed_camera(model: mujoco.MjModel, camera: str, height: int) -> tuple[np.ndarray, np.ndarray, float]:
    """World position, rotation (camera to world) and focal length (pixels) of a fixed camera."""
    cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if cam_id < 0:
        raise ValueError(f"camera: the scene has no camera named {camera!r}")
    if model.cam_bodyid[cam_id] != 0 or model.cam_mode[cam_id] != mujoco.mjtCamLight.mjCAMLIGHT_FIXED:
        raise ValueError(f"camera: {camera!r} must be fixed in the world frame")
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)
    focal = 0.5 * height / np.tan(0.5 * np.radians(model.cam_fovy[cam_id]))
    return data.cam_xpos[cam_id].copy(), data.cam_xmat[cam_id].reshape(3, 3).copy(), float(focal)


def camera_rays(model: mujoco.MjModel, camera: str, width: int, height: int, pixels_uv: np.ndarray):
    """Origin and unit directions (world frame) of rays through frame pixel coordinates.

    Args:
        model: the scene; the camera must be fixed in the world.
        camera: camera name.
        width, height: the full frame's size in pixels.
        pixels_uv: (P, 2) continuous pixel coordinates (u right, v down; pixel centres at .5).
    """
    origin, rotation, focal = _fixed_camera(model, camera, height)
    x = (pixels_uv[:, 0] - 0.5 * width) / focal
    y = -(pixels_uv[:, 1] - 0.5 * height) / focal
    directions = np.stack([x, y, -np.ones_like(x)], axis=-1) @ rotation.T
    directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
    return origin.astype(np.float32), directions.astype(np.float32)


def _read_only(array: np.ndarray) -> np.ndarray:
    view = array.view()
    view.flags.writeable = False
    return view


def _host_device():
    """The CPU device, where the backend has one (None: JAX's default device)."""
    try:
        return jax.local_devices(backend="cpu")[0]
    except RuntimeError:
        return None


@dataclasses.dataclass(frozen=True)
class _GeomGroup:
    """The rendered geoms of one type: their ids and sizes."""

    kind: str
    ids: np.ndarray  # (G,) geom ids
    sizes: np.ndarray  # (G, 3) MuJoCo geom_size


# The ray-primitive tests work on coordinates one at a time: o is a ray origin's (x, y, z) in
# the geom's frame (scalars) and d the rays' directions there ((P,) arrays each), so each test
# is elementwise on the rays and XLA fuses a whole cast into one loop, without (P, 3) arrays.
def _safe(x):
    """x pushed away from 0 by at least _EPS, keeping its sign (for a division)."""
    return jnp.where(jnp.abs(x) < _EPS, jnp.where(x < 0, -_EPS, _EPS), x)


def _box_hits(o, d, size):
    """Entry distance and |cos| of incidence of rays on a box of half sizes `size` (slabs)."""
    near, far = [], []
    for k in range(3):
        t1 = (-size[k] - o[k]) / _safe(d[k])
        t2 = (size[k] - o[k]) / _safe(d[k])
        near.append(jnp.minimum(t1, t2))
        far.append(jnp.maximum(t1, t2))
    t_enter = jnp.maximum(jnp.maximum(near[0], near[1]), near[2])
    t_exit = jnp.minimum(jnp.minimum(far[0], far[1]), far[2])
    hit = (t_exit >= t_enter) & (t_enter > 0)
    # The face entered is the slab entered last (the first of equals, as argmax picks).
    first = (near[0] >= near[1]) & (near[0] >= near[2])
    cos = jnp.where(first, jnp.abs(d[0]), jnp.where(near[1] >= near[2], jnp.abs(d[1]), jnp.abs(d[2])))
    return jnp.where(hit, t_enter, jnp.inf), cos


def _cylinder_hits(o, d, size):
    """Entry distance and |cos| on a cylinder along local z (size: radius, half-height)."""
    radius, half = size[0], size[1]
    (ox, oy, oz), (dx, dy, dz) = o, d
    # Side: solved about the ray's closest approach to the axis, not as b^2 - ac, which
    # cancels catastrophically in float32 for a distant camera and millimetre radii.
    a = dx * dx + dy * dy
    safe_a = jnp.maximum(a, _EPS)
    t_axis = -(ox * dx + oy * dy) / safe_a
    qx, qy = ox + t_axis * dx, oy + t_axis * dy
    chord2 = radius * radius - (qx * qx + qy * qy)  # squared half chord, in the xy plane
    t_side = t_axis - jnp.sqrt(jnp.maximum(chord2, 0.0) / safe_a)
    side_ok = (chord2 >= 0) & (a > _EPS) & (t_side > 0) & (jnp.abs(oz + t_side * dz) <= half)
    cos_side = jnp.sqrt(jnp.maximum(chord2, 0.0) * a) / radius  # |n . d| at the entry point
    # The cap facing o (sign(oz) * half; where oz is 0, |oz| > half fails below).
    t_cap = (jnp.sign(oz) * half - oz) / jnp.where(jnp.abs(dz) < _EPS, _EPS, dz)
    cap_x, cap_y = ox + t_cap * dx, oy + t_cap * dy
    cap_ok = (t_cap > 0) & (cap_x * cap_x + cap_y * cap_y <= radius * radius) & (jnp.abs(oz) > half)
    t_side = jnp.where(side_ok, t_side, jnp.inf)
    t_cap = jnp.where(cap_ok, t_cap, jnp.inf)
    return jnp.minimum(t_side, t_cap), jnp.where(t_cap < t_side, jnp.abs(dz), cos_side)


def _sphere_hits(o, d, size):
    """Entry distance and |cos| on a sphere (size: radius); solved about the closest approach."""
    radius = size[0]
    t_centre = -(o[0] * d[0] + o[1] * d[1] + o[2] * d[2])
    closest = [o[k] + t_centre * d[k] for k in range(3)]
    chord2 = radius * radius - (closest[0] * closest[0] + closest[1] * closest[1] + closest[2] * closest[2])
    t = t_centre - jnp.sqrt(jnp.maximum(chord2, 0.0))
    hit = (chord2 >= 0) & (t > 0)
    cos = jnp.sqrt(jnp.maximum(chord2, 0.0)) / radius
    return jnp.where(hit, t, jnp.inf), cos


RAY_HITS = {"box": _box_hits, "cylinder": _cylinder_hits, "sphere": _sphere_hits}
"""The ray-primitive tests by geom kind: `(o, d, size) -> (entry distance or inf, |cos| of
incidence)`, o the rays' origin and d their directions, one coordinate at a time in the
geom's frame (`to_local`), `size` its MuJoCo geom_size."""


def lit(albedo, cos):
    """Gray level of a surface of `albedo` hit at `cos` (the cosine between the ray and the
    surface normal, clipped at 0): the ambient term plus the diffuse term times `cos`."""
    return albedo * (_AMBIENT + _DIFFUSE * jnp.clip(cos, 0.0, 1.0))


def _group_geoms(model: mujoco.MjModel, mask: np.ndarray) -> tuple[_GeomGroup, ...]:
    groups = []
    for type_id, kind in _SUPPORTED.items():
        ids = np.flatnonzero(mask & (model.geom_type == type_id))
        if ids.size:
            groups.append(_GeomGroup(kind, ids, model.geom_size[ids].astype(np.float32)))
    return tuple(groups)


def to_local(vector, rot):
    """A world vector's coordinates (each any shape) in a frame rotated by `rot` (local to
    world; `rot[j][k]`, an array or nested sequences of scalars)."""
    return tuple(vector[0] * rot[0][k] + vector[1] * rot[1][k] + vector[2] * rot[2][k] for k in range(3))


def _cast_groups(groups, geom_xpos, geom_xmat, origin, directions):
    """Nearest hit over groups of geoms: (geom_id or -1, depth or inf, |cos| of incidence).

    The geoms are tested one after the other in the groups' order; a nearer hit replaces the
    one so far, so of equally near hits the first geom's stands.
    """
    directions = jnp.asarray(directions)
    d_world = (directions[:, 0], directions[:, 1], directions[:, 2])
    num_rays = directions.shape[0]
    best_id, best, best_cos = jnp.full(num_rays, -1, jnp.int32), jnp.full(num_rays, jnp.inf), jnp.zeros(num_rays)
    for group in groups:
        for geom, size in zip(group.ids, group.sizes, strict=True):
            pos, rot = geom_xpos[geom], geom_xmat[geom]
            o = to_local(jnp.asarray(origin) - pos, rot)
            t, cos = RAY_HITS[group.kind](o, to_local(d_world, rot), [float(x) for x in size])
            nearer = t < best
            best_id = jnp.where(nearer, int(geom), best_id)
            best = jnp.where(nearer, t, best)
            best_cos = jnp.where(nearer, cos, best_cos)
    return best_id, best, jnp.where(jnp.isfinite(best), best_cos, 0.0)


def _read_at(depth, shade, offset, shape):
    """A patch's (depth, shade) samples read at another patch's samples: `offset` (2,) is where
    that patch starts in this one's samples, `shape` its size; inf depth (no hit) outside."""
    rows = jnp.arange(shape[0]) + offset[0]
    cols = jnp.arange(shape[1]) + offset[1]
    inside = ((rows >= 0) & (rows < depth.shape[0]))[:, None] & ((cols >= 0) & (cols < depth.shape[1]))[None, :]
    rows, cols = jnp.clip(rows, 0, depth.shape[0] - 1), jnp.clip(cols, 0, depth.shape[1] - 1)
    return jnp.where(inside, depth[rows][:, cols], jnp.inf), jnp.where(inside, shade[rows][:, cols], 0.0)


@dataclasses.dataclass(frozen=True)
class _Window:
    """A moving geom cast inside a (rows, cols) window of ROI samples."""

    geom: int
    kind: str
    size: np.ndarray  # (3,) MuJoCo geom_size
    rows: int
    cols: int


@dataclasses.dataclass(frozen=True)
class _Patch:
    """The moving geoms of one body tree, drawn inside a (rows, cols) window of output pixels."""

    root: int  # the body tree's root body
    groups: tuple[_GeomGroup, ...]  # the tree's geoms, by type
    corners: np.ndarray  # (geoms, 8, 3) bounding-box corners, each geom's frame
    geoms: np.ndarray  # (geoms,) ids, the corners' order
    rows: int
    cols: int


def _box_corners(kind: str, size: np.ndarray) -> np.ndarray:
    """(8, 3) corners of a geom's bounding box in its own frame."""
    half = {"box": size, "cylinder": size[[0, 0, 1]], "sphere": size[[0, 0, 0]]}[kind]
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64)
    return signs * half


@dataclasses.dataclass(frozen=True)
class _CameraProjection:
    """Pinhole projection of world points onto the ROI's sample grid (row, col; centres at k)."""

    origin: np.ndarray  # (3,)
    rotation: np.ndarray  # (3, 3) camera to world
    focal: float  # frame pixels
    frame_size: tuple[int, int]  # width, height
    roi: tuple[int, int, int, int]
    samples: int  # per side

    @classmethod
    def of(cls, model: mujoco.MjModel, config: RenderConfig) -> _CameraProjection:
        origin, rotation, focal = _fixed_camera(model, config.camera, config.frame_height)
        return cls(
            origin,
            rotation,
            focal,
            (config.frame_width, config.frame_height),
            tuple(config.roi),
            config.image_size * config.supersample,
        )

    def bounds(self, corners_local, xpos, xmat, xp):
        """Min and max (row, col) over the projected corners; xpos (..., 3), xmat (..., 3, 3).

        A convex geom's silhouette lies in its projected bounding box, so only the samples
        from floor(min) to floor(max) on each axis can hit it.
        """
        world = xpos[..., None, :] + xp.einsum("...jk,ck->...cj", xmat, xp.asarray(corners_local, xpos.dtype))
        camera = (world - xp.asarray(self.origin, xpos.dtype)) @ xp.asarray(self.rotation, xpos.dtype)
        depth = -camera[..., 2]  # in front of the camera: positive
        width, height = self.frame_size
        u = 0.5 * width + self.focal * camera[..., 0] / depth
        v = 0.5 * height - self.focal * camera[..., 1] / depth
        x, y, w, h = self.roi
        grid = xp.stack([(v - y) * self.samples / h - 0.5, (u - x) * self.samples / w - 0.5], axis=-1)
        return xp.min(grid, axis=-2), xp.max(grid, axis=-2)


class Renderer:
    """Renders the scene's camera with rays against its primitive geoms, in pure JAX.

    All methods are pure functions of the geom poses and are safe under `jit` and `vmap`.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        config: RenderConfig = RenderConfig(),
        windows: dict[int, tuple[int, int]] | None = None,
        patches: dict[int, tuple[int, int]] | None = None,
    ):
        """Args:
        model: the scene.
        config: camera, ROI and observation size.
        windows: optional `{geom_id: (rows, cols)}` for every moving visible geom, the size of
            the window of ROI samples its silhouette always fits (see `fit_windows`); `frame`
            then casts each of them only inside its window.
        patches: optional `{root_body_id: (rows, cols)}` for every body tree with moving
            visible geoms, the size in output pixels of the patch that always holds its geoms'
            silhouettes (see `fit_patches`); `frame` then draws only inside the patches.
            Exclusive with `windows`.
        """
        self.config = config
        self._model = model
        visible = (model.geom_group < _VISIBLE_GROUPS) & (model.geom_rgba[:, 3] > 0)
        unsupported = np.flatnonzero(visible & ~np.isin(model.geom_type, list(_SUPPORTED)))
        if unsupported.size:
            names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, int(i)) or f"#{i}" for i in unsupported]
            raise ValueError(f"renderer: visible geoms of unsupported type (box, cylinder, sphere only): {names}")
        # Geoms of the world body never move, and neither does the camera: their layer of the
        # observation is computed once here and composited by depth with the moving geoms.
        static = model.geom_bodyid == 0
        self._all_groups = _group_geoms(model, visible)
        self._moving_groups = _group_geoms(model, visible & ~static)
        rgba = np.where(
            (model.geom_matid >= 0)[:, None], model.mat_rgba[np.maximum(model.geom_matid, 0)], model.geom_rgba
        )
        self._albedo = (rgba[:, :3] @ np.array([0.299, 0.587, 0.114])).astype(np.float32)
        self._origin, self._directions = self._observation_rays()
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        static_xpos = np.asarray(data.geom_xpos, np.float32)
        static_xmat = np.asarray(data.geom_xmat, np.float32).reshape(-1, 3, 3)
        # One compiled call on the host, not a hundred eager ops (each a compilation on a GPU).
        cast_static = jax.jit(functools.partial(_cast_groups, _group_geoms(model, visible & static)))
        with jax.default_device(_host_device()):
            static_hits = cast_static(static_xpos, static_xmat, self._origin, self._directions)
        self._static_layer = tuple(np.asarray(x) for x in static_hits)
        self._camera = _CameraProjection.of(model, config)
        if windows is not None and patches is not None:
            raise ValueError("renderer: windows and patches are two ways to draw the moving geoms; give one")
        self.windows = None if windows is None else self._checked_windows(windows)
        static_shade = jax.jit(self.shade)
        with jax.default_device(_host_device()):
            self._static_shade = np.asarray(static_shade(self._static_layer[0], self._static_layer[2]))
            self._static_frame = np.asarray(jax.jit(self._to_frame)(self._static_shade))
        self.patches = None if patches is None else self._checked_patches(patches)

    @property
    def origin(self) -> np.ndarray:
        """(3,) float32, world frame: where every observation ray starts (the fixed camera's position)."""
        return _read_only(self._origin)

    @property
    def directions(self) -> np.ndarray:
        """(P, 3) float32 unit vectors, world frame: the observation's rays, one per ROI sample,
        P = (image_size * supersample)**2 in row-major order (what `cast` and `frame` cast)."""
        return _read_only(self._directions)

    @property
    def static_samples(self) -> tuple[np.ndarray, np.ndarray]:
        """The static geoms' layer at the observation's rays: depth ((P,) float32, inf for no
        hit) and shade ((P,) float32 gray level), in `directions`' order."""
        return _read_only(self._static_layer[1]), _read_only(self._static_shade)

    @property
    def static_frame(self) -> np.ndarray:
        """(image_size, image_size) uint8: the observation frame of the static geoms alone."""
        return _read_only(self._static_frame)

    @property
    def albedo(self) -> np.ndarray:
        """(ngeom,) float32: each geom's gray albedo, which `shade` lights."""
        return _read_only(self._albedo)

    def _checked_windows(self, windows: dict[int, tuple[int, int]]) -> tuple[_Window, ...]:
        n = self.config.image_size * self.config.supersample
        moving = {int(i): (g.kind, g.sizes[k]) for g in self._moving_groups for k, i in enumerate(g.ids)}
        if set(windows) != set(moving):
            raise ValueError(f"windows: expected one per moving geom {sorted(moving)}, got {sorted(windows)}")
        checked = []
        for geom, (rows, cols) in sorted(windows.items()):
            if not (1 <= rows <= n and 1 <= cols <= n):
                raise ValueError(f"windows: geom {geom}: ({rows}, {cols}) is not within 1..{n} samples per side")
            kind, size = moving[geom]
            checked.append(_Window(geom, kind, size, int(rows), int(cols)))
        return tuple(checked)

    def with_windows(self, windows: dict[int, tuple[int, int]]) -> Renderer:
        """This renderer, casting each moving geom inside a window of the given size."""
        windowed = copy.copy(self)
        windowed.patches = None
        windowed.windows = self._checked_windows(windows)
        return windowed

    def _moving_trees(self) -> dict[int, list[tuple[int, str, np.ndarray]]]:
        """The moving visible geoms `(id, kind, size)` of each body tree, by its root body."""
        trees: dict[int, list] = {}
        for group in self._moving_groups:
            for geom, size in zip(group.ids, group.sizes, strict=True):
                root = int(self._model.body_rootid[self._model.geom_bodyid[geom]])
                trees.setdefault(root, []).append((int(geom), group.kind, size))
        return {root: sorted(geoms, key=lambda g: g[0]) for root, geoms in sorted(trees.items())}

    def _checked_patches(self, patches: dict[int, tuple[int, int]]) -> tuple[_Patch, ...]:
        n = self.config.image_size
        trees = self._moving_trees()
        if set(patches) != set(trees):
            raise ValueError(
                f"patches: expected one per moving body tree (root bodies {sorted(trees)}), got {sorted(patches)}"
            )
        checked = []
        for root, (rows, cols) in sorted(patches.items()):
            if not (1 <= rows <= n and 1 <= cols <= n):
                raise ValueError(f"patches: body {root}: ({rows}, {cols}) is not within 1..{n} pixels per side")
            corners = np.stack([_box_corners(kind, size) for _, kind, size in trees[root]])
            geoms = np.array([geom for geom, _, _ in trees[root]])
            groups = tuple(
                _GeomGroup(g.kind, g.ids[np.isin(g.ids, geoms)], g.sizes[np.isin(g.ids, geoms)])
                for g in self._moving_groups
                if np.isin(g.ids, geoms).any()
            )
            checked.append(_Patch(root, groups, corners, geoms, int(rows), int(cols)))
        return tuple(checked)

    def with_patches(self, patches: dict[int, tuple[int, int]]) -> Renderer:
        """This renderer, drawing the moving geoms inside patches of the given sizes (pixels)."""
        patched = copy.copy(self)
        patched.windows = None
        patched.patches = self._checked_patches(patches)
        return patched

    def _pixel_bounds(self, corners, geoms, xpos, xmat, xp):
        """First and last output pixel (row, col) covered by a body tree's projected bounding
        boxes, clipped to the frame; xpos (..., ngeom, 3)."""
        n, s = self.config.image_size, self.config.supersample
        lo, hi = [], []
        for k, geom in enumerate(geoms):
            geom_lo, geom_hi = self._camera.bounds(corners[k], xpos[..., geom, :], xmat[..., geom, :, :], xp)
            lo.append(geom_lo)
            hi.append(geom_hi)
        lo, hi = xp.min(xp.stack(lo), axis=0), xp.max(xp.stack(hi), axis=0)
        first = xp.clip(xp.floor(xp.clip(xp.floor(lo), 0, n * s - 1) / s), 0, n - 1)
        last = xp.clip(xp.floor(xp.clip(xp.floor(hi), 0, n * s - 1) / s), 0, n - 1)
        return first, last

    def fit_patches(self, geom_xpos, geom_xmat, margin: int = 1) -> dict[int, tuple[int, int]]:
        """Patch sizes (output pixels) that hold every moving body tree's geoms over a set of poses.

        Args:
            geom_xpos: (M, ngeom, 3) geom positions of M sample states covering the poses the
                caller will render.
            geom_xmat: (M, ngeom, 3, 3) the matching rotations.
            margin: extra pixels on each side, for poses between the samples.

        Returns:
            `{root_body_id: (rows, cols)}`, capped at the frame's size.
        """
        n = self.config.image_size
        xpos, xmat = np.asarray(geom_xpos, np.float64), np.asarray(geom_xmat, np.float64)
        patches = {}
        for root, geoms in self._moving_trees().items():
            corners = np.stack([_box_corners(kind, size) for _, kind, size in geoms])
            first, last = self._pixel_bounds(corners, [g for g, _, _ in geoms], xpos, xmat, np)
            extent = np.max(last - first, axis=0) + 1 + 2 * margin
            patches[root] = (int(min(extent[0], n)), int(min(extent[1], n)))
        return patches

    def patch_starts(self, geom_xpos, geom_xmat) -> tuple[jax.Array, jax.Array]:
        """Top-left output pixel (row, col) of each patch, and whether every body tree fits its patch.

        Returns:
            starts: (patches, 2) int32.
            fits: () bool, False if some geom's projected bounding box leaves its patch.
        """
        n = self.config.image_size
        starts, fits = [], jnp.ones((), bool)
        for patch in self.patches:
            first, last = self._pixel_bounds(patch.corners, patch.geoms, geom_xpos, geom_xmat, jnp)
            first, last = first.astype(jnp.int32), last.astype(jnp.int32)
            shape = jnp.array([patch.rows, patch.cols])
            start = jnp.clip(first - (shape - (last - first + 1)) // 2, 0, n - shape)
            fits &= jnp.all((first >= start) & (last < start + shape))
            starts.append(start)
        return jnp.stack(starts).astype(jnp.int32), fits

    def _patched_frame(self, geom_xpos, geom_xmat):
        """`frame`, drawn inside the patches only: the static frame with each patch written in."""
        n, s = self.config.image_size, self.config.supersample
        directions = jnp.asarray(self._directions).reshape(n * s, n * s, 3)
        static_depth = jnp.asarray(self._static_layer[1]).reshape(n * s, n * s)
        static_shade = jnp.asarray(self._static_shade).reshape(n * s, n * s)
        starts, _ = self.patch_starts(geom_xpos, geom_xmat)
        hits = []  # each tree's own geoms in its own patch: (corner, shape, depth, shade), samples
        for patch, start in zip(self.patches, starts, strict=True):
            corner, shape = start * s, (patch.rows * s, patch.cols * s)
            rays = jax.lax.dynamic_slice(directions, (corner[0], corner[1], 0), (*shape, 3)).reshape(-1, 3)
            geom_id, depth, cos = _cast_groups(patch.groups, geom_xpos, geom_xmat, self._origin, rays)
            hits.append((corner, shape, depth.reshape(shape), self.shade(geom_id, cos).reshape(shape)))
        frame = jnp.asarray(self._static_frame)
        for p, (corner, shape, _, _) in enumerate(hits):
            depth = jax.lax.dynamic_slice(static_depth, corner, shape)
            shade = jax.lax.dynamic_slice(static_shade, corner, shape)
            for q, (other_corner, _, other_depth, other_shade) in enumerate(hits):
                if q != p:  # another tree, where its patch overlaps this one
                    other_depth, other_shade = _read_at(other_depth, other_shade, corner - other_corner, shape)
                in_front = other_depth < depth
                depth = jnp.minimum(other_depth, depth)
                shade = jnp.where(in_front, other_shade, shade)
            pixels = self._to_frame(shade, (shape[0] // s, shape[1] // s))
            frame = jax.lax.dynamic_update_slice(frame, pixels, (starts[p][0], starts[p][1]))
        return frame

    def _to_frame(self, shade, shape: tuple[int, int] | None = None) -> jax.Array:
        """Samples' gray levels, (rows * s, cols * s) or flat, averaged over each pixel's
        supersample block and rounded to uint8, (rows, cols) (default: the whole frame)."""
        s, n = self.config.supersample, self.config.image_size
        rows, cols = shape or (n, n)
        image = shade.reshape(rows, s, cols, s).mean(axis=(1, 3))
        return jnp.round(jnp.clip(image, 0.0, 1.0) * 255.0).astype(jnp.uint8)

    def fit_windows(self, geom_xpos, geom_xmat, margin: int = 2) -> dict[int, tuple[int, int]]:
        """Window sizes that hold every moving geom's silhouette over a set of poses.

        Args:
            geom_xpos: (M, ngeom, 3) geom positions of M sample states covering the poses the
                caller will render (for example the corners and interior of a workspace).
            geom_xmat: (M, ngeom, 3, 3) the matching rotations.
            margin: extra samples on each side, for poses between the samples.

        Returns:
            `{geom_id: (rows, cols)}`, capped at the ROI's samples per side.
        """
        n = self.config.image_size * self.config.supersample
        xpos, xmat = np.asarray(geom_xpos, np.float64), np.asarray(geom_xmat, np.float64)
        windows = {}
        for group in self._moving_groups:
            for geom, size in zip(group.ids, group.sizes, strict=True):
                lo, hi = self._camera.bounds(_box_corners(group.kind, size), xpos[:, geom], xmat[:, geom], np)
                first, last = np.clip(np.floor(lo), 0, n - 1), np.clip(np.floor(hi), 0, n - 1)  # inside the ROI
                extent = np.max(last - first, axis=0) + 1 + 2 * margin  # (rows, cols)
                windows[int(geom)] = (int(min(extent[0], n)), int(min(extent[1], n)))
        return windows

    def window_starts(self, geom_xpos, geom_xmat) -> tuple[jax.Array, jax.Array]:
        """Top-left sample (row, col) of each window, and whether every silhouette fits its window.

        Returns:
            starts: (windows, 2) int32.
            fits: () bool, False if some geom's projected bounding box leaves its window.
        """
        n = self.config.image_size * self.config.supersample
        starts, fits = [], jnp.ones((), bool)
        for w in self.windows:
            lo, hi = self._camera.bounds(_box_corners(w.kind, w.size), geom_xpos[w.geom], geom_xmat[w.geom], jnp)
            shape = jnp.array([w.rows, w.cols])
            first = jnp.clip(jnp.floor(lo), 0, n - 1).astype(jnp.int32)  # the samples inside the ROI
            last = jnp.clip(jnp.floor(hi), 0, n - 1).astype(jnp.int32)
            start = jnp.clip(first - (shape - (last - first + 1)) // 2, 0, n - shape)
            fits &= jnp.all((first >= start) & (last < start + shape))
            starts.append(start)
        return jnp.stack(starts).astype(jnp.int32), fits

    def _windowed_layer(self, geom_xpos, geom_xmat):
        """`observation_layer`, with each moving geom cast only inside its window."""
        n = self.config.image_size * self.config.supersample
        geom_id, depth, cos = (jnp.asarray(x).reshape(n, n) for x in self._static_layer)
        directions = jnp.asarray(self._directions).reshape(n, n, 3)
        starts, _ = self.window_starts(geom_xpos, geom_xmat)
        for w, start in zip(self.windows, starts, strict=True):
            rays = jax.lax.dynamic_slice(directions, (start[0], start[1], 0), (w.rows, w.cols, 3))
            group = (_GeomGroup(w.kind, np.array([w.geom]), w.size[None]),)
            _, hit_depth, hit_cos = _cast_groups(group, geom_xpos, geom_xmat, self._origin, rays.reshape(-1, 3))
            # Composite inside the window only: read its part of the layer, write it back.
            corner, shape = (start[0], start[1]), (w.rows, w.cols)
            old_id, old_depth, old_cos = (jax.lax.dynamic_slice(x, corner, shape) for x in (geom_id, depth, cos))
            hit_depth, hit_cos = hit_depth.reshape(shape), hit_cos.reshape(shape)
            in_front = hit_depth < old_depth
            geom_id = jax.lax.dynamic_update_slice(geom_id, jnp.where(in_front, w.geom, old_id), corner)
            depth = jax.lax.dynamic_update_slice(depth, jnp.minimum(hit_depth, old_depth), corner)
            cos = jax.lax.dynamic_update_slice(cos, jnp.where(in_front, hit_cos, old_cos), corner)
        return geom_id.ravel(), depth.ravel(), self.shade(geom_id.ravel(), cos.ravel())

    def _observation_rays(self):
        cfg = self.config
        x, y, w, h = cfg.roi
        n = cfg.image_size * cfg.supersample
        u = x + (np.arange(n) + 0.5) * (w / n)
        v = y + (np.arange(n) + 0.5) * (h / n)
        uu, vv = np.meshgrid(u, v)  # (n, n), row-major: rows are v
        pixels = np.stack([uu.ravel(), vv.ravel()], axis=-1)
        return camera_rays(self._model, cfg.camera, cfg.frame_width, cfg.frame_height, pixels)

    def cast(self, geom_xpos, geom_xmat, origin=None, directions=None):
        """Casts rays against the visible geoms.

        Args:
            geom_xpos: (ngeom, 3) geom positions in the world.
            geom_xmat: (ngeom, 3, 3) geom rotations (local to world).
            origin, directions: the rays; by default the observation's ROI samples.

        Returns:
            geom_id: (P,) int32, the first geom each ray hits, -1 for none.
            depth: (P,) distance along the ray, inf for none.
            shade: (P,) gray level in [0, 1] (0 for none).
        """
        origin = self._origin if origin is None else origin
        directions = self._directions if directions is None else directions
        geom_id, depth, cos = _cast_groups(self._all_groups, geom_xpos, geom_xmat, origin, directions)
        return geom_id, depth, self.shade(geom_id, cos)

    def shade(self, geom_id, cos):
        """Gray level in [0, 1] of ray hits: each geom's albedo lit by the headlight
        (`lit`); 0 where `geom_id` is -1 (no hit). Any shape, elementwise."""
        albedo = jnp.asarray(self._albedo)[jnp.maximum(geom_id, 0)]
        return jnp.where(geom_id >= 0, lit(albedo, cos), 0.0)

    def observation_layer(self, geom_xpos, geom_xmat):
        """Like `cast` on the observation's rays, with the static geoms' layer precomputed."""
        static_id, static_depth, static_cos = (jnp.asarray(x) for x in self._static_layer)
        geom_id, depth, cos = _cast_groups(self._moving_groups, geom_xpos, geom_xmat, self._origin, self._directions)
        in_front = depth < static_depth
        geom_id = jnp.where(in_front, geom_id, static_id)
        cos = jnp.where(in_front, cos, static_cos)
        return geom_id, jnp.minimum(depth, static_depth), self.shade(geom_id, cos)

    def frame(self, geom_xpos, geom_xmat) -> jax.Array:
        """The observation frame: the ROI in grayscale, (image_size, image_size) uint8."""
        if self.patches is not None:
            return self._patched_frame(geom_xpos, geom_xmat)
        layer = self.observation_layer if self.windows is None else self._windowed_layer
        _, _, shade = layer(geom_xpos, geom_xmat)
        return self._to_frame(shade)

    def _frame_rays(self, width: int | None, height: int | None):
        width = width or self.config.frame_width
        height = height or self.config.frame_height
        uu, vv = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
        pixels = np.stack([uu.ravel(), vv.ravel()], axis=-1)
        return (width, height), camera_rays(self._model, self.config.camera, width, height, pixels)

    def segmentation(self, geom_xpos, geom_xmat, width: int | None = None, height: int | None = None):
        """Geom ids of the full camera frame at one ray per pixel centre, (height, width) int32."""
        (width, height), (origin, directions) = self._frame_rays(width, height)
        geom_id, _, _ = self.cast(geom_xpos, geom_xmat, origin, directions)
        return geom_id.reshape(height, width)

    def full_frame(self, geom_xpos, geom_xmat, width: int | None = None, height: int | None = None):
        """The whole camera frame in grayscale at one ray per pixel, (height, width) uint8."""
        (width, height), (origin, directions) = self._frame_rays(width, height)
        _, _, shade = self.cast(geom_xpos, geom_xmat, origin, directions)
        return jnp.round(jnp.clip(shade, 0, 1) * 255).astype(jnp.uint8).reshape(height, width)
