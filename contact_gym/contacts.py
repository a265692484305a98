"""Ground-truth extrinsic contacts of the held object: extraction, projection, heatmaps.

An *extrinsic* contact is any active MuJoCo contact between the held object's geom and a
geom that does not belong to the robot (the collision bitmasks already keep the held
object from touching the robot, so gripper contacts never appear here).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, fields

import cv2
import mujoco
import numpy as np

from contact_gym.camera import in_image, project

PARTNER_KINDS = ("table", "floor", "object", "fixture", "robot", "other")


@dataclass(eq=False)
class ContactSet:
    """Extrinsic contacts of one frame, one row per contact point.

    Attributes
    ----------
    pos_world:
        (N, 3) contact positions in the world frame, m.
    pixel:
        (N, 2) projected pixel (u, v) = (column, row), float; meaningful where
        ``in_image``.
    cam_depth:
        (N,) depth of the point along the camera z axis, m.
    in_image:
        (N,) the point projects inside the image and lies in front of the camera.
    visible:
        (N,) in the image and not occluded: the rendered depth at its pixel is not
        nearer than ``cam_depth - visibility_tol``.
    normal:
        (N, 3) unit contact normal in the world frame, pointing from the partner into the
        held object (the direction in which the partner pushes the held object).
    force_normal:
        (N,) normal contact force, N (>= 0).
    force_tangential:
        (N,) magnitude of the friction force, N.
    partner:
        (N,) name of the partner geom (or body, for unnamed geoms).
    partner_kind:
        (N,) one of ``PARTNER_KINDS``.
    """

    pos_world: np.ndarray
    pixel: np.ndarray
    cam_depth: np.ndarray
    in_image: np.ndarray
    visible: np.ndarray
    normal: np.ndarray
    force_normal: np.ndarray
    force_tangential: np.ndarray
    partner: np.ndarray
    partner_kind: np.ndarray

    def __len__(self) -> int:
        return int(self.pos_world.shape[0])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ContactSet):
            return NotImplemented
        return all(
            np.array_equal(getattr(self, f.name), getattr(other, f.name)) for f in fields(self)
        )

    __hash__ = None  # mutable arrays inside

    @classmethod
    def empty(cls) -> ContactSet:
        return cls(
            pos_world=np.zeros((0, 3)),
            pixel=np.zeros((0, 2)),
            cam_depth=np.zeros(0),
            in_image=np.zeros(0, bool),
            visible=np.zeros(0, bool),
            normal=np.zeros((0, 3)),
            force_normal=np.zeros(0),
            force_tangential=np.zeros(0),
            partner=np.zeros(0, dtype=object),
            partner_kind=np.zeros(0, dtype=object),
        )

    def select(self, mask: np.ndarray) -> ContactSet:
        """The subset of rows where ``mask`` is True."""
        return ContactSet(**{f.name: getattr(self, f.name)[mask] for f in fields(self)})

    def as_dict(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def geom_kinds(
    model: mujoco.MjModel,
    table_geoms: set[int],
    floor_geoms: set[int],
    object_bodies: set[int],
    robot_bodies: set[int],
    fixture_bodies: set[int] = frozenset(),
) -> tuple[np.ndarray, np.ndarray]:
    """Per-geom partner kind and display name (looked up once per compiled scene)."""
    kinds = np.empty(model.ngeom, dtype=object)
    names = np.empty(model.ngeom, dtype=object)
    for g in range(model.ngeom):
        body = int(model.geom_bodyid[g])
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
        names[g] = name or mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body) or f"geom{g}"
        if g in table_geoms:
            kinds[g] = "table"
        elif g in floor_geoms:
            kinds[g] = "floor"
        elif body in object_bodies:
            kinds[g] = "object"
        elif body in fixture_bodies or body == 0:
            kinds[g] = "fixture"
        elif body in robot_bodies:
            kinds[g] = "robot"
        else:
            kinds[g] = "other"
    return kinds, names


class ContactExtractor:
    """Pulls the held object's extrinsic contacts out of ``mjData`` each frame."""

    def __init__(
        self,
        model: mujoco.MjModel,
        held_geoms: np.ndarray,
        kinds: np.ndarray,
        names: np.ndarray,
        max_penetration_gap: float = 1e-4,
    ):
        self.model = model
        self.held = np.zeros(model.ngeom, dtype=bool)
        self.held[np.asarray(held_geoms, int)] = True
        self.kinds, self.names = kinds, names
        self.gap = max_penetration_gap
        self._force = np.zeros(6)

    def extract(
        self,
        data: mujoco.MjData,
        K: np.ndarray,
        T_cam_world: np.ndarray,
        depth_image: np.ndarray | None,
        visibility_tol: float = 0.01,
    ) -> ContactSet:
        """Contacts of this frame; ``depth_image`` (metres) decides occlusion."""
        n = data.ncon
        if n == 0:
            return ContactSet.empty()
        con = data.contact
        geom = con.geom[:n]
        is_held = self.held[geom]
        rows = np.flatnonzero(
            (is_held[:, 0] ^ is_held[:, 1])
            & (con.dist[:n] <= self.gap)
            & (con.efc_address[:n] >= 0)
        )
        if rows.size == 0:
            return ContactSet.empty()
        pos = con.pos[rows].copy()
        frame_normal = con.frame[rows, :3]
        held_second = is_held[rows, 1]
        # MuJoCo's normal points from geom1 to geom2; flip it so it points into the held one.
        normal = np.where(held_second[:, None], frame_normal, -frame_normal)
        partner_geom = np.where(held_second, geom[rows, 0], geom[rows, 1])
        f_n = np.empty(rows.size)
        f_t = np.empty(rows.size)
        for k, i in enumerate(rows):
            mujoco.mj_contactForce(self.model, data, int(i), self._force)
            f_n[k] = self._force[0]
            f_t[k] = np.hypot(self._force[1], self._force[2])
        uv, z = project(pos, K, T_cam_world)
        if depth_image is None:
            h = w = 0
            inside = np.zeros(rows.size, bool)
        else:
            h, w = depth_image.shape
            inside = in_image(uv, w, h) & (z > 0)
        visible = np.zeros(rows.size, dtype=bool)
        if inside.any():
            iu = np.clip(np.rint(uv[inside, 0]).astype(int), 0, w - 1)
            iv = np.clip(np.rint(uv[inside, 1]).astype(int), 0, h - 1)
            seen = depth_image[iv, iu]
            visible[inside] = (seen > 0) & (seen >= z[inside] - visibility_tol)
        return ContactSet(
            pos_world=pos,
            pixel=uv,
            cam_depth=z,
            in_image=inside,
            visible=visible,
            normal=normal,
            force_normal=f_n,
            force_tangential=f_t,
            partner=self.names[partner_geom],
            partner_kind=self.kinds[partner_geom],
        )


def contact_map(contacts: ContactSet, height: int, width: int, occluded: bool = True) -> np.ndarray:
    """(H, W) uint8 binary map, 1 at the nearest pixel of each in-image contact.

    With ``occluded=False`` only visible contacts are drawn.
    """
    out = np.zeros((height, width), dtype=np.uint8)
    mask = contacts.in_image if occluded else contacts.visible
    if mask.any():
        uv = contacts.pixel[mask]
        u = np.clip(np.rint(uv[:, 0]).astype(int), 0, width - 1)
        v = np.clip(np.rint(uv[:, 1]).astype(int), 0, height - 1)
        out[v, u] = 1
    return out


@functools.lru_cache(maxsize=16)
def _blur_peak(sigma: float) -> float:
    delta = np.zeros((64, 64), np.float32)
    delta[32, 32] = 1.0
    return float(cv2.GaussianBlur(delta, (0, 0), sigma).max())


def heatmap(binary_map: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of a binary contact map, scaled so an isolated contact peaks at 1.

    ``sigma`` in pixels; values are clipped to [0, 1] where blobs overlap. float32.
    """
    if sigma <= 0:
        return binary_map.astype(np.float32)
    if not binary_map.any():  # most frames: skip the blur
        return np.zeros(binary_map.shape, np.float32)
    blurred = cv2.GaussianBlur(binary_map.astype(np.float32), (0, 0), sigma)
    return np.minimum(blurred / _blur_peak(float(sigma)), 1.0).astype(np.float32)
