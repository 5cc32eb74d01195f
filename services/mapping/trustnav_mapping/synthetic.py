"""A box world with exact depth and signed distance, for the bench and the tests.

Axis-aligned boxes, some of them glass (depth sees through them, reliability 0 there), ray-cast
with the slab method: no simulator needed to time or check the mapping core.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from trustnav_mapping.projection import Intrinsics, world_rays


@dataclass(frozen=True)
class Box:
    """Axis-aligned box [lo, hi] in world metres. Glass is invisible to depth and has reliability 0;
    glossy boxes are seen by depth but only half trusted (reliability 0.5: the soft layer)."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    glass: bool = False
    glossy: bool = False


@dataclass(frozen=True)
class BoxWorld:
    boxes: list[Box] = field(default_factory=list)

    @staticmethod
    def room(size: tuple[float, float, float] = (10.0, 10.0, 4.0), wall: float = 0.2) -> BoxWorld:
        """A closed room [0, size] (floor at z=0) with a pillar, a crate, a glossy cabinet and a
        glass pane."""
        sx, sy, sz = size
        shell = [
            Box((-wall, -wall, -wall), (sx + wall, sy + wall, 0.0)),
            Box((-wall, -wall, sz), (sx + wall, sy + wall, sz + wall)),
            Box((-wall, -wall, 0.0), (0.0, sy + wall, sz)),
            Box((sx, -wall, 0.0), (sx + wall, sy + wall, sz)),
            Box((0.0, -wall, 0.0), (sx, 0.0, sz)),
            Box((0.0, sy, 0.0), (sx, sy + wall, sz)),
        ]
        inner = [
            Box((6.0, 4.0, 0.0), (6.6, 4.6, sz)),
            Box((3.0, 6.5, 0.0), (4.0, 7.5, 1.0)),
            Box((8.0, 2.0, 0.0), (9.0, 3.5, 1.8), glossy=True),
            Box((7.0, 6.0, 0.0), (7.05, 9.0, 2.5), glass=True),
        ]
        return BoxWorld(shell + inner)

    def signed_distance(self, points: np.ndarray, include_glass: bool = True) -> np.ndarray:
        """Exact signed distance [m] of float (N, 3) points to the union of boxes (negative
        inside). Returns float32 (N,)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        best = np.full(len(p), np.inf)
        for box in self.boxes:
            if box.glass and not include_glass:
                continue
            lo, hi = np.array(box.lo), np.array(box.hi)
            centre, half = (lo + hi) / 2, (hi - lo) / 2
            q = np.abs(p - centre) - half
            outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
            inside = np.minimum(q.max(axis=1), 0.0)
            best = np.minimum(best, outside + inside)
        return best.astype(np.float32)

    def render(
        self, intrinsics: Intrinsics, height: int, width: int, T_world_camera: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Ray-cast z-depth and reliability for a camera.

        Returns (depth float32 (H, W) [m], NaN where no box is hit; reliability float32 (H, W):
        0 where the first surface along the ray is glass, 0.5 where it is glossy, else 1). Depth
        passes through glass."""
        o = T_world_camera[:3, 3]
        # Unit z in the camera, so the hit parameter t is the z-depth.
        dirs = world_rays(intrinsics, (height, width), T_world_camera[:3, :3]).reshape(-1, 3)
        dirs = dirs.astype(np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / dirs
        depth = np.full(len(dirs), np.inf)
        glossy = np.zeros(len(dirs), dtype=bool)
        first_glass = np.full(len(dirs), np.inf)
        for box in self.boxes:
            t1 = (np.array(box.lo) - o) * inv
            t2 = (np.array(box.hi) - o) * inv
            t_near = np.nanmax(np.minimum(t1, t2), axis=1)
            t_far = np.nanmin(np.maximum(t1, t2), axis=1)
            hit = (t_far >= np.maximum(t_near, 0.0)) & np.isfinite(t_near)
            t = np.where(hit, np.maximum(t_near, 0.0), np.inf)
            if box.glass:
                first_glass = np.minimum(first_glass, t)
            else:
                nearer = t < depth
                glossy = np.where(nearer, box.glossy, glossy)
                depth = np.where(nearer, t, depth)
        reliability = np.where(first_glass < depth, 0.0, np.where(glossy, 0.5, 1.0))
        depth = np.where(np.isfinite(depth), depth, np.nan).astype(np.float32)
        return depth.reshape(height, width), reliability.astype(np.float32).reshape(height, width)


def look_at(position: np.ndarray, target: np.ndarray) -> np.ndarray:
    """4x4 T_world_camera of an optical frame (x right, y down, z forward) at ``position`` looking
    at ``target`` in a z-up world. The view direction must not be vertical."""
    position = np.asarray(position, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - position
    z /= np.linalg.norm(z)
    x = np.cross(z, (0.0, 0.0, 1.0))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, position
    return T


def intrinsics_for(width: int, height: int, hfov_deg: float = 87.0) -> Intrinsics:
    """Pinhole intrinsics (fx, fy, cx, cy) with square pixels and the given horizontal field of
    view (87 deg: a RealSense D455's depth)."""
    fx = (width / 2) / np.tan(np.radians(hfov_deg) / 2)
    return (float(fx), float(fx), (width - 1) / 2, (height - 1) / 2)
