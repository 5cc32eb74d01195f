"""The simulated RGB-D camera: renders an RgbdFrame from a vehicle pose, as a camera driver would.

Pure core (`SimCamera.frame`): VehicleState in, RgbdFrame out, with the camera's mount on the
body. The service around it (cli_camera.py) only moves messages.
"""

import math
from dataclasses import dataclass

import numpy as np

from trustnav_schemas.geometry import R_FLU_OPTICAL, Intrinsics, Pose
from trustnav_schemas.messages import RgbdFrame, VehicleState
from trustnav_sim.camera import CameraModel
from trustnav_sim.render import Renderer
from trustnav_sim.scene import Scene


@dataclass(frozen=True)
class CameraMount:
    """Where the camera sits on the body (FLU): offset [m] and a downward pitch [deg]."""

    offset_m: tuple[float, float, float] = (0.08, 0.0, 0.02)
    pitch_down_deg: float = 8.0

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in self.offset_m):
            raise ValueError(f"camera mount offset must be finite, got {self.offset_m}")
        if not -60.0 <= self.pitch_down_deg <= 60.0:
            raise ValueError(f"camera pitch must be within ±60 deg, got {self.pitch_down_deg}")

    def T_body_camera(self) -> np.ndarray:
        """4x4 transform of the camera optical frame in the body frame."""
        pitch = math.radians(self.pitch_down_deg)
        # Pitch down = rotation about body +y by +pitch (FLU: nose down).
        c, s = math.cos(pitch), math.sin(pitch)
        pitch_down = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        transform = np.eye(4)
        transform[:3, :3] = pitch_down @ R_FLU_OPTICAL
        transform[:3, 3] = self.offset_m
        return transform


class SimCamera:
    """Renders the scene from the camera on a vehicle at a given state."""

    def __init__(
        self,
        scene: Scene,
        name: str = "sim_d455",
        camera: CameraModel | None = None,
        mount: CameraMount | None = None,
    ):
        self.name = name
        self.renderer = Renderer(scene, camera or CameraModel())
        self.mount = mount or CameraMount()
        self._T_body_camera = self.mount.T_body_camera()
        fx, fy, cx, cy = self.renderer.camera.intrinsics()
        cam = self.renderer.camera
        self.intrinsics = Intrinsics(width=cam.width, height=cam.height, fx=fx, fy=fy, cx=cx, cy=cy)

    def T_world_camera(self, state: VehicleState) -> np.ndarray:
        return state.pose.matrix() @ self._T_body_camera

    def frame(self, state: VehicleState, frame_id: int, stamp_ns: int) -> RgbdFrame:
        """The RgbdFrame (RGB + stereo depth, NaN invalid) seen from ``state``'s pose."""
        T = self.T_world_camera(state)
        observation = self.renderer.observe(T)
        return RgbdFrame(
            stamp_ns=stamp_ns,
            camera=self.name,
            frame_id=frame_id,
            rgb=observation.rgb,
            depth=observation.depth_stereo.astype(np.float32),
            intrinsics=self.intrinsics,
            T_world_camera=Pose.from_matrix(T),
        )
