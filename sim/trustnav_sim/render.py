"""A ray-cast renderer whose stereo depth fails the way a real one does.

Rays are cast on the CPU with open3d's RaycastingScene. Diffuse surfaces carry a procedural texture
in surface coordinates and baked Lambert light (point lights with shadows, plus ambient); glass
reflects by Schlick-Fresnel and transmits through the pane; mirrors and glossy surfaces reflect;
emitters overexpose and bloom. Both stereo views are rendered and matched with SGBM, so glass,
mirror and glare failures come out of the optics rather than being painted on."""

import functools
import logging
import math
import zlib
from dataclasses import dataclass

import numpy as np

from trustnav_sim.camera import CameraModel, pixel_directions, right_camera_pose
from trustnav_sim.materials import MATERIAL_IDS, Material
from trustnav_sim.scene import Scene
from trustnav_sim.stereo import StereoConfig, StereoMatcher, pool_columns

logger = logging.getLogger(__name__)

_ID = {m: np.uint8(i) for m, i in MATERIAL_IDS.items()}
_SPECIAL = np.zeros(len(MATERIAL_IDS), bool)  # by id: materials that reflect or transmit
_SPECIAL[[_ID[Material.GLOSSY], _ID[Material.MIRROR], _ID[Material.GLASS]]] = True
_TEXTURE_SIZE = 512  # texels per side of the tiling noise texture (power of two)
_REMAP_COLUMNS = 1024  # texture lookups are laid out in rows this wide (OpenCV wants < 2**15)
_TEXEL_M = 0.012  # texel edge on the surface [m]: ~one pixel at 2 m (at 5 m with 2x matching)
_DETAIL_M = 2.5  # surfaces nearer than this [m] gain a texture octave 4x finer
_MAX_EDGE_M = 0.75  # faces are tessellated so baked light varies smoothly across them
_EPS = 1e-3  # ray offset off a surface [m]
_MIN_WEIGHT = 0.05  # a secondary ray is traced only if it adds at least this share of a pixel
_MAX_BATCHES = 16  # bound on ray generations (panes entered without a bounce included)

# Optics. Radiance is linear; 1.0 is white at the fixed exposure.
_GLASS_F0 = 0.04
_GLASS_TRANSMISSION = np.array([0.9, 0.95, 0.92], dtype=np.float32)
_MIRROR_REFLECTANCE = np.array([0.88, 0.9, 0.9], dtype=np.float32)
_GLOSSY_REFLECTANCE = 0.35
_EMITTER_RADIANCE = np.array([4.0, 3.9, 3.6], dtype=np.float32)
_BLOOM_SIGMA = 0.02  # bloom kernel sigma as a fraction of the image width
_BLOOM_GAIN = 0.6
_BLOOM_SHRINK = 4  # the bloom is blurred at 1 / this resolution
_NOISE_DN = 1.0  # sensor noise, grey levels (0..255)


@dataclass
class Observation:
    """One left-camera observation. Images are (H, W) at the camera's resolution.

    rgb: uint8 (H, W, 3). depth_stereo: float32 [m] z-depth from SGBM, NaN invalid.
    depth_true: float32 [m] z-depth of the first surface (glass and mirrors solid), NaN no hit.
    material: uint8 ids (materials.MATERIAL_IDS). saturation: float32 in [0, 1], how far past
    white the pixel was exposed (bloom included). intrinsics: (fx, fy, cx, cy) [px].
    T_world_camera: float64 (4, 4), optical frame."""

    rgb: np.ndarray
    depth_stereo: np.ndarray
    depth_true: np.ndarray
    material: np.ndarray
    saturation: np.ndarray
    intrinsics: tuple[float, float, float, float]
    T_world_camera: np.ndarray


@functools.cache
def _noise_texture(seed: int = 7) -> np.ndarray:
    """float32 (S, S) in [0, 1], read-only: tiling multi-octave value noise, the surface pattern
    of diffuse materials (fine octaves give stereo something to match, coarse ones look like
    grime). Built once per process: every renderer shares it."""
    import cv2

    rng = np.random.default_rng(seed)
    out = np.zeros((_TEXTURE_SIZE, _TEXTURE_SIZE), dtype=np.float32)
    for cells, weight in ((8, 0.25), (32, 0.25), (128, 0.3), (512, 0.2)):
        base = rng.random((cells, cells), dtype=np.float32)
        tiled = np.tile(base, (3, 3))
        up = cv2.resize(
            tiled, (3 * _TEXTURE_SIZE, 3 * _TEXTURE_SIZE), interpolation=cv2.INTER_CUBIC
        )
        out += weight * up[_TEXTURE_SIZE : 2 * _TEXTURE_SIZE, _TEXTURE_SIZE : 2 * _TEXTURE_SIZE]
    lo, hi = np.percentile(out, [1, 99])
    texture = np.clip((out - lo) / (hi - lo), 0.0, 1.0).astype(np.float32)
    texture.flags.writeable = False
    return texture


def _palette(index: int, material: Material, is_room_face: int) -> np.ndarray:
    """A deterministic base colour per box (cardboard, rack paint, concrete) so scenes look varied."""
    rng = np.random.default_rng(zlib.crc32(f"{index}:{material}".encode()))
    if is_room_face >= 0:
        return np.array([0.55, 0.55, 0.53] if is_room_face < 4 else [0.45, 0.45, 0.47], np.float32)
    if material is Material.GLOSSY:
        return np.array([0.35, 0.36, 0.38], np.float32)
    choices = np.array(
        [
            [0.62, 0.45, 0.28],
            [0.7, 0.55, 0.35],
            [0.85, 0.45, 0.1],
            [0.2, 0.35, 0.7],
            [0.6, 0.6, 0.6],
            [0.4, 0.42, 0.45],
        ],
        np.float32,
    )
    return choices[rng.integers(len(choices))] * rng.uniform(0.85, 1.1)


# Face k of a box: normal along local axis k // 2 with sign (+, -)[k % 2]; tangents (axis b, c).
_FACE_AXES = ((0, 1, 2), (1, 0, 2), (2, 0, 1))


# Rows of the packed per-triangle attribute table (float32 (17, T)), gathered once per hit.
_N, _ALB, _U, _U0, _V, _V0, _E = (
    slice(0, 3),
    slice(3, 6),
    slice(6, 9),
    9,
    slice(10, 13),
    13,
    slice(14, 17),
)


class _Geometry:
    """Triangles of every box and of the room with per-triangle optics, texture frames and baked
    per-vertex irradiance, and the open3d scene to cast against. Arrays of points and
    directions are (3, n) (one contiguous row per axis), which keeps numpy's arithmetic fast."""

    def __init__(self, scene: Scene, threads: int = 1) -> None:
        import open3d as o3d

        self._o3d = o3d
        self.threads = threads
        verts: list[np.ndarray] = []
        tris: list[np.ndarray] = []
        rows: list[np.ndarray] = []
        mats: list[np.ndarray] = []
        owner: list[np.ndarray] = []
        n_vert = 0
        lo, hi = scene.bounds_array
        solids = [(b.center, b.size, b.yaw, b.material, False) for b in scene.boxes]
        room = [((lo + hi) / 2, hi - lo, 0.0, Material.DIFFUSE, True)]
        boxes = solids + room
        # Box frames (centre, half size, yaw cosine and sine), for leaving a pane analytically.
        self.box_frame = np.array(
            [
                [*center, *(np.asarray(size) / 2), math.cos(yaw), math.sin(yaw)]
                for center, size, yaw, _, _ in boxes
            ],
            np.float32,
        ).T
        for index, (center, size, yaw, material, is_room) in enumerate(boxes):
            center = np.asarray(center, np.float64)
            half = np.asarray(size, np.float64) / 2
            c, s = math.cos(yaw), math.sin(yaw)
            rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            rng = np.random.default_rng(zlib.crc32(f"tex:{index}".encode()))
            albedo = None if is_room else _palette(index, material, -1)
            for face in range(6):
                a, bx, cx = _FACE_AXES[face // 2]
                sign = 1.0 if face % 2 == 0 else -1.0
                nu = max(1, math.ceil(2 * half[bx] / _MAX_EDGE_M))
                nv = max(1, math.ceil(2 * half[cx] / _MAX_EDGE_M))
                gu, gv = np.meshgrid(
                    np.linspace(-half[bx], half[bx], nu + 1),
                    np.linspace(-half[cx], half[cx], nv + 1),
                    indexing="ij",
                )
                local = np.zeros((nu + 1, nv + 1, 3))
                local[..., a] = sign * half[a]
                local[..., bx], local[..., cx] = gu, gv
                verts.append((local.reshape(-1, 3) @ rot.T) + center)
                ij = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
                q00, q10, q01, q11 = ij[:-1, :-1], ij[1:, :-1], ij[:-1, 1:], ij[1:, 1:]
                face_tris = np.concatenate(
                    [
                        np.stack([q00, q10, q11], -1).reshape(-1, 3),
                        np.stack([q00, q11, q01], -1).reshape(-1, 3),
                    ]
                )
                tris.append(face_tris + n_vert)
                n_vert += (nu + 1) * (nv + 1)
                normal, u_axis, v_axis = np.zeros(3), np.zeros(3), np.zeros(3)
                normal[a] = -sign if is_room else sign  # the room's faces look inwards
                u_axis[bx], v_axis[cx] = 1.0 / _TEXEL_M, 1.0 / _TEXEL_M
                normal, u_axis, v_axis = rot @ normal, rot @ u_axis, rot @ v_axis
                offset = rng.uniform(0, _TEXTURE_SIZE, 2)
                row = np.zeros(17)
                row[_N], row[_U], row[_V] = normal, u_axis, v_axis
                row[_ALB] = _palette(index, material, face) if is_room else albedo
                row[_U0] = offset[0] - center @ u_axis
                row[_V0] = offset[1] - center @ v_axis
                rows.append(np.repeat(row[:, None], len(face_tris), axis=1))
                mats.append(np.full(len(face_tris), _ID[material], np.uint8))
                owner.append(np.full(len(face_tris), index, np.int32))
        self.vertices = np.concatenate(verts).astype(np.float32)
        self.triangles = np.concatenate(tris).astype(np.uint32)
        self.material = np.concatenate(mats)
        # Indexed by triangle ids, where -1 (no hit) picks the appended NONE.
        self.material_ext = np.append(self.material, _ID[Material.NONE])
        self.box_of = np.concatenate(owner)
        self.attr = np.concatenate(rows, axis=1).astype(np.float32)
        self.raycaster = o3d.t.geometry.RaycastingScene()
        self.raycaster.add_triangles(
            o3d.core.Tensor.from_numpy(self.vertices), o3d.core.Tensor.from_numpy(self.triangles)
        )
        vertex_irradiance = self._bake(scene)
        self.attr[_E] = vertex_irradiance[self.triangles].T
        self.attr = np.ascontiguousarray(self.attr)
        # Stand-in radiance of rays not traced (out of bounces or too faint to matter): the
        # median unshaded radiance of the scene's surfaces.
        self.standin = float(np.median(self.attr[_ALB].mean(axis=0) * self.attr[_E].mean(axis=0)))

    def _bake(self, scene: Scene) -> np.ndarray:
        """float32 (V,) irradiance at each vertex: ambient + sum_l I_l cos / d^2, shadowed by
        opaque triangles (light passes glass)."""
        o3d = self._o3d
        vnormal = np.zeros_like(self.vertices)
        vnormal[self.triangles.reshape(-1)] = np.repeat(self.attr[_N].T, 3, axis=0)
        e = np.full(len(self.vertices), scene.ambient, np.float32)
        if not scene.lights:
            return e
        opaque = self.material != _ID[Material.GLASS]
        shadow = o3d.t.geometry.RaycastingScene()
        shadow.add_triangles(
            o3d.core.Tensor.from_numpy(self.vertices),
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(self.triangles[opaque])),
        )
        p = self.vertices + vnormal * _EPS * 5
        for light in scene.lights:
            to = np.asarray(light.position, np.float32)[None] - p
            dist = np.maximum(np.linalg.norm(to, axis=1), 1e-6)
            cos = np.einsum("ij,ij->i", to, vnormal) / dist
            rays = np.concatenate([p, to / dist[:, None]], axis=1).astype(np.float32)
            t = shadow.cast_rays(o3d.core.Tensor.from_numpy(rays))["t_hit"].numpy()
            lit = (cos > 0) & (t >= dist - 0.02)
            e += np.where(lit, light.intensity * cos / np.maximum(dist, 0.1) ** 2, 0.0).astype(
                np.float32
            )
        return e

    def cast(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rays o (3, n) or one origin (3, 1), d (3, n) -> t_hit (n,) [units of |d|], triangle
        (n,) int32 (-1: none), barycentric (2, n)."""
        rays = np.empty((d.shape[1], 6), np.float32)
        rays[:, :3], rays[:, 3:] = o.T, d.T
        hit = self.raycaster.cast_rays(
            self._o3d.core.Tensor.from_numpy(rays), nthreads=self.threads
        )
        # open3d marks a miss with the id 2**32 - 1, which reads as -1 in int32.
        tri = hit["primitive_ids"].numpy().view(np.int32)
        return hit["t_hit"].numpy(), tri, hit["primitive_uvs"].numpy().T

    def material_of(self, tri: np.ndarray) -> np.ndarray:
        """uint8 material ids of triangles ``tri`` (-1 gives NONE)."""
        return np.take(self.material_ext, tri)

    def exit_distance(self, p: np.ndarray, d: np.ndarray, tri: np.ndarray) -> np.ndarray:
        """Distance (n,) along unit d (3, n) from p (3, n), on triangles ``tri`` (n,), to where
        the ray leaves the box it just entered (slab test in the box frame)."""
        f = np.take(self.box_frame, self.box_of[tri], axis=1)
        c, s = f[6], f[7]
        rel = p - f[0:3]
        lo = np.stack([c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1], rel[2]])
        ld = np.stack([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]])
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (np.copysign(f[3:6], ld) - lo) / ld
        return np.where(np.abs(ld) > 1e-9, t, np.inf).min(axis=0)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _gather(a: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Columns k of a (r, n) -> (r, len(k)) (np.take is several times faster than a[:, k])."""
    return np.take(a, k, axis=1)


class Renderer:
    """Renders Observations of one scene (the ray-casting structures are built once, here)."""

    def __init__(
        self,
        scene: Scene,
        camera: CameraModel | None = None,
        stereo: StereoConfig | None = None,
        threads: int = 1,
    ) -> None:
        """``threads``: ray-casting threads (1 suits one renderer per worker process; 0 = all)."""
        self.scene = scene
        self.camera = camera or CameraModel()
        self.stereo_config = stereo or StereoConfig()
        self._matcher = StereoMatcher(self.stereo_config)
        self._geometry = _Geometry(scene, threads)
        self._texture = _noise_texture()
        cam, s = self.camera, self.stereo_config.scale
        fx, fy, cx, cy = cam.intrinsics()
        # Matching images: s times the columns; matching column s*u looks exactly along output
        # column u, so the true depth and material come from the same primary rays.
        self._match_intrinsics = (fx * s, fy, cx * s, cy)
        self._match_size = (cam.width * s, cam.height)
        dirs = pixel_directions(*self._match_size, self._match_intrinsics).reshape(-1, 3).T
        self._match_norm = np.sqrt(_dot(dirs, dirs))  # |ray| per metre of z-depth
        self._match_unit = np.ascontiguousarray(dirs / self._match_norm)
        noise_rng = np.random.default_rng(11)
        pad = 16
        self._noise = np.round(
            noise_rng.normal(0.0, _NOISE_DN, (3, cam.height + pad, cam.width * s + pad))
        ).astype(np.float32)

    # --- shading -------------------------------------------------------------------------------

    def _sample(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Bilinear lookup of the tiling texture at texel coordinates u, v (n,) -> (n,)."""
        import cv2

        n = len(u)
        rows = -(-n // _REMAP_COLUMNS)
        maps = np.zeros((2, rows * _REMAP_COLUMNS), np.float32)
        maps[0, :n], maps[1, :n] = u, v
        maps -= np.floor(maps * (1.0 / _TEXTURE_SIZE)) * _TEXTURE_SIZE  # into [0, S]
        maps = maps.reshape(2, rows, _REMAP_COLUMNS)
        # One C pass instead of four gathers; the wrap border joins the tile's edges.
        texels = cv2.remap(
            self._texture, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP
        )
        return texels.reshape(-1)[:n]

    def _diffuse(
        self, p: np.ndarray, tri: np.ndarray, bary: np.ndarray, dist: np.ndarray
    ) -> np.ndarray:
        """Lambert radiance (3, n): albedo x texture x baked irradiance at hit points p (3, n)
        on triangles ``tri`` (n,) with barycentrics (2, n), ``dist`` (n,) [m] from the ray's
        origin. Surfaces closer than _DETAIL_M gain a finer octave (a poor man's mip map: a
        fixed texel would be blurry up close or alias far away)."""
        a = np.take(self._geometry.attr[3:], tri, axis=1)  # rows from _ALB on; normals unused
        u = _dot(p, a[3:6]) + a[6]
        v = _dot(p, a[7:10]) + a[10]
        pattern = self._sample(u, v)
        near = np.flatnonzero(dist < _DETAIL_M)
        if len(near):
            w = np.clip((_DETAIL_M - dist[near]) / (0.5 * _DETAIL_M), 0.0, 1.0)
            fine = self._sample(u[near] * 4.0 + 97.0, v[near] * 4.0 + 31.0)
            pattern[near] = np.clip(pattern[near] + w * (fine - 0.5), 0.0, 1.0)
        shade = pattern * 0.65 + 0.35
        e = a[11:14]
        irradiance = e[0] * (1.0 - bary[0] - bary[1]) + e[1] * bary[0] + e[2] * bary[1]
        return a[0:3] * (shade * irradiance)

    def _render(self, o: np.ndarray, d: np.ndarray, budget: int) -> tuple:
        """Linear radiance (3, n) along rays from one origin o (3, 1) with unit directions d
        (3, n), and their primary cast (t, triangle ids).

        Rays are traced generation by generation, one cast per generation: every reflection or
        transmission of a generation is a ray of the next, weighted by the share of its pixel it
        carries. ``budget`` bounds the bounces along a path; rays out of bounces or fainter than
        _MIN_WEIGHT are not traced and add the scene's stand-in radiance instead."""
        g = self._geometry
        n = d.shape[1]
        out = None
        t, tri, bary = g.cast(o, d)
        primary = (t, tri)
        pix = weight = None  # primary generation: every pixel, weight 1
        left = np.full(n, budget, np.int8)
        for _ in range(_MAX_BATCHES):
            mat = g.material_of(tri)
            # Every ray is shaded as diffuse (cheaper than picking the diffuse ones out), then the
            # other materials overwrite theirs; a miss (tri -1) shades a point at the origin.
            miss = tri < 0
            p = d * np.where(miss, 0.0, t)
            p += o
            rad = self._diffuse(p, tri, bary, t)
            clear = miss | (mat == _ID[Material.MIRROR]) | (mat == _ID[Material.GLASS])
            if clear.any():
                rad[:, clear] = 0.0
            emitter = mat == _ID[Material.EMITTER]
            if emitter.any():
                rad[:, emitter] = _EMITTER_RADIANCE[:, None]
            rays = self._spawn(o, d, t, tri, mat, rad, left, weight)
            if weight is not None:
                rad *= weight
            if out is None:
                out = rad
            else:  # a pixel can have several rays in a generation: sum them
                flat = (np.arange(3)[:, None] * n + pix).reshape(-1)
                out += np.bincount(flat, rad.reshape(-1), minlength=3 * n).reshape(3, n)
            if rays is None:
                break
            o, d, parent, weight, left = rays
            pix = parent if pix is None else pix[parent]
            t, tri, bary = g.cast(o, d)
        return out, primary

    def _spawn(self, o, d, t, tri, mat, rad, left, weight):
        """The next generation of rays off the reflective and transparent hits of a cast one, or
        None. Adds the stand-in for rays not traced to ``rad`` (3, n) and scales the reflective
        hits' own light. Returns origins (3, m), unit directions (3, m), the index of each
        ray's parent (m,), weights (3, m) and bounces left (m,)."""
        g = self._geometry
        special = np.flatnonzero(np.take(_SPECIAL, mat))
        if len(special) == 0:
            return None
        ms = mat[special]
        is_glossy, glass = ms == _ID[Material.GLOSSY], ms == _ID[Material.GLASS]
        glossy = special[is_glossy]
        rad[:, glossy] *= 1.0 - _GLOSSY_REFLECTANCE
        dk = _gather(d, special)
        p = dk * t[special]
        p += o if o.shape[1] == 1 else _gather(o, special)
        nrm = np.take(g.attr[_N], tri[special], axis=1)
        facing = _dot(dk, nrm)  # < 0: the ray arrives on the outside of the face
        nrm *= np.where(facing < 0, 1.0, -1.0).astype(np.float32)  # the normal on the ray's side
        entering = glass & (facing < 0)
        leaving = glass & ~entering  # only rays that start inside a pane
        grazing = 1.0 - np.abs(facing)
        fresnel = grazing * grazing
        fresnel *= fresnel
        fresnel *= grazing
        fresnel = _GLASS_F0 + (1 - _GLASS_F0) * fresnel  # Schlick
        # Reflected share (3, k) of each special hit, and the transmitted share of glass.
        reflect = np.empty((3, len(special)), np.float32)
        reflect[:] = np.where(is_glossy, _GLOSSY_REFLECTANCE, fresnel)
        reflect[:, ms == _ID[Material.MIRROR]] = _MIRROR_REFLECTANCE[:, None]
        reflect[:, leaving] = 0.0  # leaving a thin pane: straight on, no reflection
        through = np.where(entering, 1.0 - fresnel, 0.0) * _GLASS_TRANSMISSION[:, None]
        through[:, leaving] = 1.0
        base = np.ones((3, 1), np.float32) if weight is None else _gather(weight, special)
        bounces = left[special]
        # Entering glass spends a bounce and leaves the pane on its far side; leaving a pane
        # carries on without spending one.
        step = (~leaving).astype(np.int8)
        can = bounces >= step
        parts = []
        p_through = p
        if entering.any():
            k = np.flatnonzero(entering)
            exit_m = g.exit_distance(_gather(p, k), _gather(dk, k), tri[special[k]])
            p_through = p.copy()
            p_through[:, k] += _gather(dk, k) * np.maximum(exit_m, 0.0)
        for share, origin, direction in (
            (reflect, p + nrm * _EPS, dk - 2.0 * _dot(dk, nrm) * nrm),
            (through, p_through + dk * _EPS, dk),
        ):
            w = base * share
            go = can & (w.max(axis=0) >= _MIN_WEIGHT)
            rest = np.flatnonzero(~go & (share.max(axis=0) > 0))
            if len(rest):
                rad[:, special[rest]] += _gather(share, rest) * g.standin
            k = np.flatnonzero(go)
            if len(k):
                parts.append(
                    (
                        _gather(origin, k),
                        _gather(direction, k),
                        special[k],
                        _gather(w, k),
                        bounces[k] - step[k],
                    )
                )
        if not parts:
            return None
        return tuple(np.concatenate(x, axis=-1) for x in zip(*parts, strict=True))

    def _expose(
        self, radiance: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """Linear radiance (3, H, W) -> (uint8 sRGB image (H, W, 3), saturation float32 (H, W) in
        [0, 1]). Light past white blooms into its neighbourhood before the sensor clips it."""
        import cv2

        peak = np.maximum(np.maximum(radiance[0], radiance[1]), radiance[2])
        if peak.max() > 1.0:
            bloom = self._bloom(np.maximum(peak - 1.0, 0.0))
            radiance = radiance + bloom
            peak += bloom
        saturation = np.clip((peak - 0.9) / 0.4, 0.0, 1.0)
        _, h, w = radiance.shape
        dy, dx = rng.integers(0, 16, 2)
        linear = np.clip(radiance, 0.0, 1.0).reshape(3 * h, w)
        encoded = cv2.pow(linear, 1.0 / 2.2).reshape(3, h, w)
        encoded *= 255.0
        encoded += self._noise[:, dy : dy + h, dx : dx + w]
        encoded += 0.5
        image = np.clip(encoded, 0.0, 255.0).astype(np.uint8)
        return cv2.merge(list(image)), saturation

    def _bloom(self, excess: np.ndarray) -> np.ndarray:
        """float32 (H, W): the bloom of ``excess`` (H, W), light past white. The kernel is wide
        (sigma 2% of the image width), so it is blurred at a quarter of the resolution."""
        import cv2

        h, w = excess.shape
        s = self.stereo_config.scale
        sigma = _BLOOM_SIGMA * w / s  # rows; columns are s times denser
        small_size = (max(1, w // _BLOOM_SHRINK), max(1, h // _BLOOM_SHRINK))
        small = cv2.resize(excess, small_size, interpolation=cv2.INTER_AREA)
        fy, fx = small_size[1] / h, small_size[0] / w
        small = cv2.GaussianBlur(small, (0, 0), sigmaX=sigma * s * fx, sigmaY=sigma * fy)
        bloom = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
        bloom *= _BLOOM_GAIN
        return bloom

    def _primary(self, T_world_camera: np.ndarray, budget: int = 3):
        """Render one matching-resolution view: radiance (3, H, sW) and its primary cast."""
        rot, u = T_world_camera[:3, :3].astype(np.float32), self._match_unit
        # Elementwise rather than a BLAS product: no thread pool to contend with in workers.
        d = rot[:, 0:1] * u[0] + rot[:, 1:2] * u[1] + rot[:, 2:3] * u[2]
        o = T_world_camera[:3, 3].astype(np.float32)[:, None]  # one origin for every ray
        rad, (t, tri) = self._render(o, d, budget)
        w, h = self._match_size
        return rad.reshape(3, h, w), t / self._match_norm, tri

    # --- public --------------------------------------------------------------------------------

    def truth(self, T_world_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """True z-depth float32 (H, W) [m] (NaN: no hit) and material ids uint8 (H, W): the first
        surface along each output pixel's ray."""
        cam = self.camera
        origins, dirs = cam.rays(T_world_camera)
        t, tri, _ = self._geometry.cast(origins.reshape(-1, 3).T, dirs.reshape(-1, 3).T)
        depth = np.where(tri >= 0, t, np.nan).astype(np.float32).reshape(cam.height, cam.width)
        return depth, self._geometry.material_of(tri).astype(np.uint8).reshape(
            cam.height, cam.width
        )

    def background_depth(self, T_world_camera: np.ndarray) -> np.ndarray:
        """float32 (H, W) [m]: where the first true surface is glass, the z-depth of the first
        non-glass surface straight behind it; where it is a mirror, the z-depth of its mirror
        image (the mirror point pushed back along the ray by the reflected path); NaN elsewhere.
        This is the depth a stereo camera fooled by that surface reports."""
        cam, g = self.camera, self._geometry
        origins, dirs = cam.rays(T_world_camera)
        o, d = origins.reshape(-1, 3).T.copy(), dirs.reshape(-1, 3).T.copy()
        scale = np.sqrt(_dot(d, d))  # |dir| per metre of z-depth
        unit = d / scale
        t, tri, _ = g.cast(o, unit)
        first = g.material_of(tri)
        out = np.full(len(t), np.nan, np.float32)
        travelled = t.copy()
        current = np.flatnonzero(first == _ID[Material.GLASS])
        for _ in range(8):  # walk through consecutive panes
            if len(current) == 0:
                break
            start = o[:, current] + unit[:, current] * (travelled[current] + _EPS)
            tt, tr, _ = g.cast(start, unit[:, current])
            travelled[current] += tt + _EPS
            mat = g.material_of(tr)
            done = mat != _ID[Material.GLASS]
            found = current[done & (tr >= 0)]
            out[found] = travelled[found] / scale[found]
            current = current[~done]
        mirror = np.flatnonzero(first == _ID[Material.MIRROR])
        if len(mirror):
            um = unit[:, mirror]
            p = o[:, mirror] + um * t[mirror]
            n = np.take(g.attr[_N], tri[mirror], axis=1)
            n = n * np.sign(-_dot(um, n))
            r = um - 2.0 * _dot(um, n) * n
            tt, tr, _ = g.cast(p + n * _EPS, r)
            ok = tr >= 0
            out[mirror[ok]] = (t[mirror[ok]] + tt[ok]) / scale[mirror[ok]]
        return out.reshape(cam.height, cam.width)

    def observe(self, T_world_camera: np.ndarray) -> Observation:
        """Render the left and right views, match them, and return the left Observation."""
        import cv2

        T = np.asarray(T_world_camera, dtype=np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ValueError(f"T_world_camera must be a finite 4x4 matrix, got shape {T.shape}")
        rng = np.random.default_rng(zlib.crc32(T.tobytes()))
        s, cam = self.stereo_config.scale, self.camera
        left_rad, t_left, tri_left = self._primary(T)
        right_rad, _, _ = self._primary(right_camera_pose(T, cam.baseline_m))
        left, saturation = self._expose(left_rad, rng)
        right, _ = self._expose(right_rad, rng)
        grey_l = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
        grey_r = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY)
        depth_stereo = self._matcher.depth(
            grey_l, grey_r, self._match_intrinsics[0], cam.baseline_m
        )
        rgb = left if s == 1 else np.clip(pool_columns(left, s) + 0.5, 0, 255).astype(np.uint8)
        shape = (cam.height, cam.width)
        tri = tri_left.reshape(cam.height, -1)[:, ::s]
        depth_true = np.where(tri >= 0, t_left.reshape(cam.height, -1)[:, ::s], np.nan)
        return Observation(
            rgb=np.ascontiguousarray(rgb),
            depth_stereo=depth_stereo,
            depth_true=depth_true.astype(np.float32).reshape(shape),
            material=self._geometry.material_of(tri).astype(np.uint8).reshape(shape),
            saturation=np.clip(pool_columns(saturation, s), 0.0, 1.0).astype(np.float32),
            intrinsics=cam.intrinsics(),
            T_world_camera=T,
        )
