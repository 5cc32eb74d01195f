"""The mapping core: depth (+ reliability) frames in, the local two-layer ESDF out.

Pure arrays, no bus: the service, the bench and the evaluation all drive this one class.
"""

from __future__ import annotations

import time

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from trustnav_mapping.config import MappingConfig
from trustnav_mapping.esdf import LocalEsdf, signed_distance
from trustnav_mapping.fusion import FusedMap
from trustnav_mapping.observation import Observation, observe
from trustnav_mapping.projection import Intrinsics


class SingleThreaded:
    """BLAS and OpenCV on one thread each: in force from construction, restored on leaving a
    ``with`` block (used without one, it stays in force).

    The core's matrix products are (N, 3) @ (3, 3): OpenBLAS spreads them over every core and
    spends more time handing out the work than doing it. On dev-2c `trustnav bench mapping` took
    41.9 ms of CPU per update with its default threads and 26.6 ms with one, and its wall time
    dropped too (28.5 to 26.5 ms). OpenCV's labelling and dilation of a 320x240 mask are as short:
    with its two threads here they cost 1.3 ms more CPU per update for no gain in wall time. The
    demo's supervisor sets OPENBLAS_NUM_THREADS=1 for every service; this keeps the service and
    the bench so when they are started any other way."""

    def __init__(self) -> None:
        self._blas = threadpool_limits(limits=1, user_api="blas")
        self._cv2_threads = cv2.getNumThreads()
        cv2.setNumThreads(1)

    def __enter__(self) -> SingleThreaded:
        return self

    def __exit__(self, *exc: object) -> None:
        self._blas.restore_original_limits()
        cv2.setNumThreads(self._cv2_threads)


class MappingCore:
    """Fuses frames into a world map and cuts the vehicle-centred local ESDF out of it."""

    def __init__(self, config: MappingConfig | None = None) -> None:
        self.config = config or MappingConfig()
        self.map = FusedMap(self.config)
        self.local_size = np.array(self.config.local_shape, dtype=np.int64)
        self._epoch_ns: int | None = None
        self.used_reliability = False
        #: wall milliseconds of the last update's stages: observe (points, virtual obstacles,
        #: free space), fuse (log-odds), window (cut the local grid), esdf_hard, esdf_soft
        self.stage_ms: dict[str, float] = {}

    def reset(self) -> None:
        """Forget the map (e.g. after the pose estimate relocalised)."""
        self.map.reset()
        self._epoch_ns = None

    def local_lo(self, center: np.ndarray) -> np.ndarray:
        """World voxel index of the local grid's first voxel, the grid centred on ``center`` [m]."""
        c = np.floor(np.asarray(center, dtype=np.float64) / self.config.resolution_m)
        return c.astype(np.int64) - self.local_size // 2

    def integrate(
        self,
        depth: np.ndarray,
        intrinsics: Intrinsics,
        T_world_camera: np.ndarray,
        reliability: np.ndarray | None = None,
        stamp_ns: int = 0,
        center: np.ndarray | None = None,
        clear_free_space: bool = True,
    ) -> Observation:
        """Fold one frame into the world map (see observation.observe for the arguments).

        center: where the local grid should sit [m, world] (the vehicle); None = the camera.
        Raises ValueError on bad input, leaving the map untouched."""
        started = time.perf_counter()
        obs = observe(self.config, depth, intrinsics, T_world_camera, reliability, clear_free_space)
        observed = time.perf_counter()
        if self._epoch_ns is None:
            self._epoch_ns = int(stamp_ns)
        center = obs.camera_position if center is None else np.asarray(center, dtype=np.float64)
        # The world grid rolls with the vehicle so that the local grid always lies inside it.
        self.map.ensure_contains(self.local_lo(center), self.local_size)
        self.map.integrate(obs, (int(stamp_ns) - self._epoch_ns) * 1e-9, center)
        self.used_reliability = reliability is not None
        self.stage_ms["observe"] = (observed - started) * 1e3
        self.stage_ms["fuse"] = (time.perf_counter() - observed) * 1e3
        return obs

    def local_esdf(self, center: np.ndarray, stamp_ns: int = 0) -> LocalEsdf:
        """The hard and soft signed distance fields of the local grid centred on ``center`` [m]."""
        c = self.config
        started = time.perf_counter()
        lo = self.local_lo(center)
        self.map.ensure_contains(lo, self.local_size)
        hard_occ, soft_occ, observed = self.map.window(lo, self.local_size)
        cut = time.perf_counter()
        hard = signed_distance(hard_occ, c.resolution_m, c.truncation_m, c.edt_threads)
        hard_done = time.perf_counter()
        soft = signed_distance(soft_occ, c.resolution_m, c.truncation_m, c.edt_threads)
        self.stage_ms["window"] = (cut - started) * 1e3
        self.stage_ms["esdf_hard"] = (hard_done - cut) * 1e3
        self.stage_ms["esdf_soft"] = (time.perf_counter() - hard_done) * 1e3
        return LocalEsdf(
            hard=hard,
            soft=soft,
            observed=observed,
            origin=(lo + 0.5) * c.resolution_m,
            resolution_m=c.resolution_m,
            truncation_m=c.truncation_m,
            stamp_ns=int(stamp_ns),
            used_reliability=self.used_reliability,
        )

    def update(
        self,
        depth: np.ndarray,
        intrinsics: Intrinsics,
        T_world_camera: np.ndarray,
        reliability: np.ndarray | None = None,
        stamp_ns: int = 0,
        center: np.ndarray | None = None,
        clear_free_space: bool = True,
    ) -> LocalEsdf:
        """integrate() then local_esdf(): one full update, returning the fresh local ESDF."""
        obs = self.integrate(
            depth, intrinsics, T_world_camera, reliability, stamp_ns, center, clear_free_space
        )
        return self.local_esdf(obs.camera_position if center is None else center, stamp_ns)
