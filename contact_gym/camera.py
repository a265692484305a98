"""Fixed RGB-D camera: configuration, intrinsics/extrinsics, projection and offscreen rendering.

Conventions (see design.md): the camera frame is OpenCV's (x right, y down, z forward);
``K`` is the 3x3 intrinsic matrix for the image size in use with pixel ``(u, v)`` =
(column, row) and the origin at the top-left pixel's *centre*; ``T_cam_world`` maps world
points into camera coordinates. Depth images are float32 metres along the camera z axis,
0.0 where there is no return.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import mujoco
import numpy as np

from contact_gym import robot
from contact_gym.config_checks import check_values

CAMERA_NAME = "rgbd"

# MuJoCo cameras look along -z with y up; OpenCV looks along +z with y down.
_MJ_TO_CV = np.diag([1.0, -1.0, -1.0])


@dataclass
class CameraConfig:
    """The fixed RGB-D camera.

    Attributes
    ----------
    width, height:
        Image size, px.
    fovy_deg:
        Vertical field of view, degrees.
    position:
        Optical centre in the world frame, m.
    lookat:
        World point on the optical axis, m.
    up:
        World direction that appears up in the image.
    geometry:
        ``"collision"`` renders the robot's collision meshes (about 2x faster on a CPU
        rasterizer), ``"visual"`` its visual meshes. Objects are primitives either way.
    max_depth:
        Returns farther than this become 0 (no return), m.
    msaa_samples:
        Multisamples per pixel of the offscreen buffer. Depth does not depend on it (it
        comes from a flat-colour pass and is not averaged: identical images measured);
        RGB edges are smoother with 4, at ~3x the RGB render time on a CPU rasterizer.
    curve_stacks:
        Stacks of the tessellation MuJoCo draws spheres and the ends of capsules with
        (MuJoCo's default 16). 8 moves 0.1% of the depth pixels of a scene by more than
        0.1 mm (silhouette pixels of the robot's capsules) and takes ~25% off the depth
        render time; the slices around the axis stay at MuJoCo's 28, since fewer move
        whole cylinder silhouettes.
    """

    width: int = 320
    height: int = 240
    fovy_deg: float = 55.0
    position: tuple[float, float, float] = (1.35, 0.6, 0.8)
    lookat: tuple[float, float, float] = (0.45, 0.0, 0.05)
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    geometry: str = "collision"
    max_depth: float = 3.0
    msaa_samples: int = 0
    curve_stacks: int = 8

    def __post_init__(self) -> None:
        check_values(self, positive=("max_depth",))
        if self.msaa_samples not in (0, 2, 4, 8, 16):
            raise ValueError(f"msaa_samples must be 0, 2, 4, 8 or 16, got {self.msaa_samples}")
        if not 2 <= self.curve_stacks <= 64:
            raise ValueError(f"curve_stacks must be in 2..64, got {self.curve_stacks}")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera image size must be positive, got {self.width}x{self.height}")
        if not 1.0 < self.fovy_deg < 179.0:
            raise ValueError(f"fovy_deg must be in (1, 179), got {self.fovy_deg}")
        if self.geometry not in ("collision", "visual"):
            raise ValueError(f"geometry must be 'collision' or 'visual', got {self.geometry!r}")
        if np.allclose(self.position, self.lookat):
            raise ValueError("camera position and lookat must differ")

    def intrinsics(self) -> np.ndarray:
        """3x3 ``K`` of a pinhole with square pixels (MuJoCo's camera model)."""
        f = 0.5 * self.height / np.tan(np.deg2rad(self.fovy_deg) / 2.0)
        return np.array(
            [[f, 0.0, (self.width - 1) / 2.0], [0.0, f, (self.height - 1) / 2.0], [0.0, 0.0, 1.0]]
        )

    def rotation_world_cam_mujoco(self) -> np.ndarray:
        """Rotation of the MuJoCo camera frame (x right, y up, looking along -z) in world."""
        forward = np.asarray(self.lookat, float) - np.asarray(self.position, float)
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, np.asarray(self.up, float))
        if np.linalg.norm(right) < 1e-9:
            raise ValueError("camera up vector is parallel to the viewing direction")
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        return np.column_stack([right, up, -forward])


def add_camera(spec: mujoco.MjSpec, cfg: CameraConfig) -> None:
    """Add the fixed camera to the world body of ``spec``."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, cfg.rotation_world_cam_mujoco().ravel())
    spec.worldbody.add_camera(name=CAMERA_NAME, pos=cfg.position, quat=quat, fovy=cfg.fovy_deg)


def extrinsics(model: mujoco.MjModel, data: mujoco.MjData, camera_id: int) -> np.ndarray:
    """4x4 ``T_cam_world`` (OpenCV camera frame) of a camera after ``mj_forward``."""
    r_world_cam = data.cam_xmat[camera_id].reshape(3, 3) @ _MJ_TO_CV
    t = np.eye(4)
    t[:3, :3] = r_world_cam.T
    t[:3, 3] = -r_world_cam.T @ data.cam_xpos[camera_id]
    return t


def project(points_world: np.ndarray, K: np.ndarray, T_cam_world: np.ndarray):
    """Project world points to pixels.

    Returns ``(uv, z)``: (N, 2) pixels and (N,) camera depth in metres (points behind the
    camera get z <= 0 and meaningless pixels).
    """
    pts = np.asarray(points_world, dtype=float).reshape(-1, 3)
    cam = pts @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    z = cam[:, 2]
    safe = np.where(np.abs(z) < 1e-9, 1e-9, z)
    uv = (cam[:, :2] / safe[:, None]) @ K[:2, :2].T + K[:2, 2]
    return uv, z


def backproject(uv: np.ndarray, depth: np.ndarray, K: np.ndarray, T_cam_world: np.ndarray):
    """World points of pixels ``uv`` (N, 2) at camera depths ``depth`` (N,), metres."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    z = np.asarray(depth, dtype=float).reshape(-1)
    xy = (uv - K[:2, 2]) / np.diag(K)[:2] * z[:, None]
    cam = np.column_stack([xy, z])
    r, t = T_cam_world[:3, :3], T_cam_world[:3, 3]
    return (cam - t) @ r


def in_image(uv: np.ndarray, width: int, height: int) -> np.ndarray:
    """Mask of pixels whose nearest pixel centre lies inside the image."""
    u, v = uv[:, 0], uv[:, 1]
    return (u > -0.5) & (u < width - 0.5) & (v > -0.5) & (v < height - 0.5)


def visible_groups(geometry: str) -> tuple[int, ...]:
    """Geom groups drawn for the given robot geometry kind."""
    robot_group = (
        robot.GROUP_ROBOT_COLLISION if geometry == "collision" else robot.GROUP_ROBOT_VISUAL
    )
    return (
        robot_group,
        robot.GROUP_TABLE,
        robot.GROUP_OBJECTS,
        robot.GROUP_HELD,
        robot.GROUP_FIXTURES,
    )


def _asset_signature(model: mujoco.MjModel) -> tuple:
    """What the GPU-side context depends on: meshes, textures, materials."""
    return (
        model.nmesh,
        model.nmeshvert,
        model.nmeshface,
        float(model.mesh_vert.sum()) if model.nmeshvert else 0.0,
        model.ntex,
        model.ntexdata,
        model.nhfield,
        model.nflex,
        model.nskin,
    )


def _make_gl_context(width: int, height: int):
    """An offscreen GL context of the backend named by ``MUJOCO_GL`` (default EGL).

    The backend is chosen here rather than by ``mujoco.GLContext`` because mujoco fixes its
    default when first imported, which may happen before contact_gym sets ``MUJOCO_GL``.
    """
    backend = os.environ.get("MUJOCO_GL", "egl").lower()
    try:
        if backend == "egl":
            from mujoco.egl import GLContext
        elif backend == "osmesa":
            from mujoco.osmesa import GLContext
        elif backend == "glfw":
            from mujoco.glfw import GLContext
        else:
            raise ValueError(f"unsupported MUJOCO_GL backend {backend!r} (egl, osmesa, glfw)")
        return GLContext(width, height)
    except ImportError as err:
        raise RuntimeError(
            f"could not create an offscreen OpenGL context with MUJOCO_GL={backend}; on a "
            "headless machine install EGL (libegl1, Mesa) or set MUJOCO_GL=osmesa"
        ) from err


class SceneRenderer:
    """Offscreen renderer of one fixed camera that survives model recompiles.

    ``mujoco.Renderer`` costs ~0.1 s to create; a randomized scene is recompiled every
    episode, but its meshes (the robot's) never change, so the GL context and the uploaded
    assets are kept and only the cheap ``MjvScene`` is rebuilt when the model changes.
    """

    def __init__(self, model: mujoco.MjModel, width: int, height: int, max_geom: int = 2000):
        self.width, self.height = int(width), int(height)
        self._max_geom = max_geom
        self._gl = _make_gl_context(self.width, self.height)
        self._gl.make_current()
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._option = mujoco.MjvOption()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._model: mujoco.MjModel | None = None
        self._context: mujoco.MjrContext | None = None
        self._signature: tuple | None = None
        self._rgb = np.empty((self.height, self.width, 3), dtype=np.uint8)
        self._depth = np.empty((self.height, self.width), dtype=np.float32)
        self.set_model(model)

    @property
    def model(self) -> mujoco.MjModel:
        assert self._model is not None
        return self._model

    def set_model(self, model: mujoco.MjModel) -> None:
        """Point the renderer at a (possibly recompiled) model."""
        if model.vis.global_.offwidth < self.width or model.vis.global_.offheight < self.height:
            raise ValueError(
                f"model offscreen buffer {model.vis.global_.offwidth}x"
                f"{model.vis.global_.offheight} is smaller than {self.width}x{self.height}"
            )
        self._gl.make_current()
        signature = _asset_signature(model)
        if self._context is None or signature != self._signature:
            if self._context is not None:
                self._context.free()
            self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
            # Reversed z keeps depth precision uniform over the working range.
            self._context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
            self._signature = signature
        self._model = model
        self._scene = mujoco.MjvScene(model, maxgeom=self._max_geom)
        for flag in (
            mujoco.mjtRndFlag.mjRND_SHADOW,
            mujoco.mjtRndFlag.mjRND_REFLECTION,
            mujoco.mjtRndFlag.mjRND_SKYBOX,
            mujoco.mjtRndFlag.mjRND_FOG,
            mujoco.mjtRndFlag.mjRND_HAZE,
        ):
            self._scene.flags[flag] = 0

    def _draw(
        self, data: mujoco.MjData, camera_id: int, groups: tuple[int, ...], segment: bool
    ) -> None:
        self._option.geomgroup[:] = 0
        for g in groups:
            self._option.geomgroup[g] = 1
        self._option.sitegroup[:] = 0
        self._camera.fixedcamid = camera_id
        mujoco.mjv_updateScene(
            self.model,
            data,
            self._option,
            None,
            self._camera,
            mujoco.mjtCatBit.mjCAT_ALL,
            self._scene,
        )
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = int(segment)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = int(segment)
        mujoco.mjr_render(self._rect, self._scene, self._context)

    def render(
        self,
        data: mujoco.MjData,
        camera_id: int,
        groups: tuple[int, ...],
        rgb: bool = False,
        depth: bool = True,
        max_depth: float | None = None,
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Render ``(rgb, depth)``; each is None unless asked for.

        Depth is linearized to metres along the optical axis; returns beyond ``max_depth``
        (and the empty background) are set to 0.
        """
        self._gl.make_current()
        if rgb:
            self._draw(data, camera_id, groups, segment=False)
            mujoco.mjr_readPixels(self._rgb, None, self._rect, self._context)
        if depth:
            # Depth always comes from a pass with flat id colours: no lighting or textures
            # (cheap on a CPU rasterizer), and the colour pass's depth differs from it by
            # ~1 % (and misses transparent geoms), which would make depth depend on whether
            # RGB was asked for.
            self._draw(data, camera_id, groups, segment=True)
            mujoco.mjr_readPixels(None, self._depth, self._rect, self._context)
        out_rgb = np.flipud(self._rgb).copy() if rgb else None
        out_depth = self._linearize(np.flipud(self._depth), max_depth) if depth else None
        return out_rgb, out_depth

    def _linearize(self, zbuf: np.ndarray, max_depth: float | None = None) -> np.ndarray:
        """Reversed-z buffer values to metric depth along the optical axis (0 = no return,
        or beyond ``max_depth``)."""
        extent = self.model.stat.extent
        near = np.float32(self.model.vis.map.znear * extent)
        far = np.float32(self.model.vis.map.zfar * extent)
        # The perspective matrix as glFrustum builds it, then the reversed-z remap.
        c = np.float32(-0.5) * (-(far + near) / (far - near)) - np.float32(0.5)
        d = np.float32(-0.5) * (-(np.float32(2) * far * near) / (far - near))
        # float64 for the division: the hyperbolic mapping loses precision in float32.
        # In place: a fresh 0.6 MB array per operation costs more than the arithmetic.
        metric = zbuf.astype(np.float64)
        metric += c
        np.divide(d, metric, out=metric)
        depth = metric.astype(np.float32)
        no_return = zbuf <= 0.0  # reversed z: 0 is the far plane, i.e. nothing was hit
        if max_depth is not None:
            no_return |= depth > max_depth
        np.copyto(depth, 0.0, where=no_return)
        return depth

    def render_segmentation(
        self, data: mujoco.MjData, camera_id: int, groups: tuple[int, ...]
    ) -> np.ndarray:
        """(H, W) int32 map of geom ids, -1 where no geom is seen."""
        self._gl.make_current()
        self._draw(data, camera_id, groups, segment=True)
        mujoco.mjr_readPixels(self._rgb, None, self._rect, self._context)
        ids = np.flipud(self._rgb).astype(np.int32)
        seg = ids[..., 0] + ids[..., 1] * 256 + ids[..., 2] * 65536 - 1
        geom_ids = np.full(seg.shape, -1, dtype=np.int32)
        valid = (seg >= 0) & (seg < self._scene.ngeom)
        objid = np.array([self._scene.geoms[i].objid for i in range(self._scene.ngeom)], np.int32)
        objtype = np.array(
            [self._scene.geoms[i].objtype for i in range(self._scene.ngeom)], np.int32
        )
        is_geom = objtype == int(mujoco.mjtObj.mjOBJ_GEOM)
        lookup = np.where(is_geom, objid, -1)
        geom_ids[valid] = lookup[seg[valid]]
        return geom_ids

    def close(self) -> None:
        if self._context is not None:
            self._gl.make_current()
            self._context.free()
            self._context = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass
