"""Ground-truth extrinsic contacts of the held object: extraction, projection, heatmaps.

An *extrinsic* contact is a contact between the held object's geom and a geom that does
not belong to the robot (the collision bitmasks already keep the held object from touching
the robot, so gripper contacts never appear here): every active MuJoCo contact, and, for
partners the held object does not touch this instant, every point where the two surfaces
are at most a *contact tolerance* apart (``EnvConfig.contact_tolerance``, 1 mm by default).

Why a tolerance: MuJoCo's soft contacts chatter at the physics step. Under the OU
exploration policy a held object resting on the table lifts by a fraction of a millimetre
and lands again every few 2 ms steps (median run of touching steps: 3), so whether the last
physics step of a frame touches is close to a coin flip: with touching contacts only, a
10 Hz frame reports contact in 63% of the frames whose interval had one (5 OU episodes).
Within 1 mm of any partner the same episodes show sustained runs (median 280 ms). On the
300 episodes of the first shipped training set the tolerance raises the frames with an
in-image contact from 27.9% to 47.6% and cuts the one-frame contact runs from 50% to 26%
(mean run 2.8 -> 7.6 frames). No camera resolves a 1 mm gap, so the tolerance is what makes
the label a function of what the image shows.

The near contacts come from MuJoCo's own collision detection run on a scratch ``mjData``
with the held geom's margin raised to the tolerance: the simulated physics never sees the
margin (a margin moves where MuJoCo's contact force starts, so it is not set on the model
that is stepped), near contacts have the full contact manifold of the pair (a box lying
flat reports its corners either way), and their force is 0. The box-box collider misses some
pairs a few 0.1 mm apart; those get one nearest point from ``mj_geomDistance``. Where a cheap
lower bound on every pair's distance (separating axes of the geoms' bounding boxes) already
exceeds the tolerance, as in most frames, both are skipped: the labels are the same.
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

    @property
    def total_normal_force(self) -> float:
        """Sum of the rows' normal forces, N (0.0 without contacts): the frame's contact force
        that the task rewards, force limits and ``info["contact_force"]`` read."""
        return float(self.force_normal.sum())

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


def _collision_partners(model: mujoco.MjModel, held_geoms: np.ndarray) -> list[tuple[int, int]]:
    """(held geom, other geom) pairs that the collision bitmasks let touch, robot excluded."""
    root = model.body_rootid
    pairs = []
    for h in held_geoms:
        robot_root = root[model.geom_bodyid[h]]
        for g in range(model.ngeom):
            if root[model.geom_bodyid[g]] == robot_root:
                continue
            if (model.geom_contype[g] & model.geom_conaffinity[h]) or (
                model.geom_contype[h] & model.geom_conaffinity[g]
            ):
                pairs.append((int(h), g))
    return pairs


def _read_only(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


# Shared empty results of the no-contact fast paths; read-only, and empty besides, so no
# caller can change what the next frame gets. _rows's (rows, pos, normal, partner), and
# the (pos, normal, partner, force_normal, force_tangential) of _touching and _near.
_NO_ROWS = (
    _read_only(np.zeros(0, int)),
    _read_only(np.zeros((0, 3))),
    _read_only(np.zeros((0, 3))),
    _read_only(np.zeros(0, int)),
)
_NO_CONTACTS = (*_NO_ROWS[1:], _read_only(np.zeros(0)), _read_only(np.zeros(0)))


class _PairBounds:
    """Lower bounds on the separation of (held geom, partner geom) pairs (<= 0 for pairs
    that may overlap: penetration depths are not bounded).

    Each geom lies in its bounding box (``geom_aabb``: centre and half-sizes in the geom's
    frame; the box itself for a box geom). A separating-axis test on the six face normals
    of the two boxes bounds their distance, so the geoms' distance, from below; a plane
    partner is a half-space, whose only axis is its normal. Vectorized over the pairs: a
    few numpy calls, where collision detection would cost tens of microseconds.
    """

    def __init__(self, model: mujoco.MjModel, pairs: list[tuple[int, int]]):
        pairs_arr = np.array(pairs, int).reshape(-1, 2)
        self.held, self.other = pairs_arr[:, 0], pairs_arr[:, 1]
        self.is_plane = model.geom_type[self.other] == mujoco.mjtGeom.mjGEOM_PLANE
        self.any_plane = bool(self.is_plane.any())
        aabb = model.geom_aabb
        self.held_centre, self.held_half = aabb[self.held, :3], aabb[self.held, 3:]
        # MuJoCo's box for a plane is the half-space below it, 1e10 m across: at that size
        # the arithmetic would lose micrometres, so a plane keeps only its origin (exact).
        plane = self.is_plane[:, None]
        self.other_centre = np.where(plane, 0.0, aabb[self.other, :3])
        self.other_half = np.where(plane, 0.0, aabb[self.other, 3:])
        # Primitive geoms' boxes are centred on their frames; only meshes' may be off it.
        self.off_centre = bool(self.held_centre.any() or self.other_centre.any())

    def lower_bound(self, data: mujoco.MjData) -> np.ndarray:
        """(P,) lower bounds, m, at the poses of ``data`` (after ``mj_kinematics``)."""
        # matmul, not einsum: on arrays this small einsum's setup costs 5x the arithmetic.
        rot_h = data.geom_xmat[self.held].reshape(-1, 3, 3)  # columns: the geom's axes
        rot_o = data.geom_xmat[self.other].reshape(-1, 3, 3)
        between = data.geom_xpos[self.other] - data.geom_xpos[self.held]
        if self.off_centre:
            between += (rot_o @ self.other_centre[:, :, None])[..., 0]
            between -= (rot_h @ self.held_centre[:, :, None])[..., 0]
        between = between[:, None, :]
        cross = np.abs(rot_h.transpose(0, 2, 1) @ rot_o)  # |axis_h_i . axis_o_k|
        # On axis L the boxes reach |between . L| apart less their half-widths along L.
        in_held = (between @ rot_h)[:, 0]
        in_other = (between @ rot_o)[:, 0]
        reach_h_on_o = (self.held_half[:, None, :] @ cross)[:, 0]
        reach_o_on_h = (cross @ self.other_half[:, :, None])[..., 0]
        gaps = np.concatenate(
            [
                np.abs(in_held) - self.held_half - reach_o_on_h,
                np.abs(in_other) - self.other_half - reach_h_on_o,
            ],
            axis=1,
        )
        bound = gaps.max(axis=1)
        if self.any_plane:
            # A plane bounds the half-space below it: only its normal separates, signed.
            above_plane = -in_other[:, 2] - reach_h_on_o[:, 2]
            bound = np.where(self.is_plane, above_plane, bound)
        return bound


class ContactExtractor:
    """Pulls the held object's extrinsic contacts out of ``mjData`` each frame."""

    def __init__(
        self,
        model: mujoco.MjModel,
        held_geoms: np.ndarray,
        kinds: np.ndarray,
        names: np.ndarray,
        max_penetration_gap: float = 1e-4,
        tolerance: float = 0.0,
    ):
        if not np.isfinite(tolerance) or tolerance < 0:
            raise ValueError(f"contact tolerance must be a distance >= 0 m, got {tolerance}")
        self.model = model
        self.held = np.zeros(model.ngeom, dtype=bool)
        self.held_geoms = np.asarray(held_geoms, int)
        self.held[self.held_geoms] = True
        self.kinds, self.names = kinds, names
        self.gap = max_penetration_gap
        self.tolerance = float(tolerance)
        self._force = np.zeros(6)
        self._scratch = mujoco.MjData(model) if self.tolerance > 0 else None
        self._partners = _collision_partners(model, self.held_geoms) if self._scratch else []
        self._bounds = _PairBounds(model, self._partners)
        self._fromto = np.zeros(6)

    def extract(
        self,
        data: mujoco.MjData,
        K: np.ndarray,
        T_cam_world: np.ndarray,
        depth_image: np.ndarray | None,
        visibility_tol: float = 0.01,
    ) -> ContactSet:
        """Contacts of this frame; ``depth_image`` (metres) decides occlusion."""
        touching = self._touching(data)
        parts = [touching]
        if self._scratch is not None:
            parts.append(self._near(data, touching_partners=touching[2]))
        parts = [part for part in parts if len(part[0])]
        if not parts:  # most frames: nothing to concatenate or project
            return ContactSet.empty()
        pos, normal, partner_geom, f_n, f_t = (
            np.concatenate([part[i] for part in parts]) for i in range(5)
        )
        uv, z = project(pos, K, T_cam_world)
        if depth_image is None:
            h = w = 0
            inside = np.zeros(len(pos), bool)
        else:
            h, w = depth_image.shape
            inside = in_image(uv, w, h) & (z > 0)
        visible = np.zeros(len(pos), dtype=bool)
        if inside.any():
            # in_image keeps the points whose nearest pixel is in the image: no clipping.
            pix = np.rint(uv[inside]).astype(int)
            seen = depth_image[pix[:, 1], pix[:, 0]]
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

    def _rows(self, data: mujoco.MjData, max_dist: float, active_only: bool) -> tuple:
        """Held-object rows of ``data.contact`` with dist <= ``max_dist``: (rows, pos,
        normal into the held object, partner geom)."""
        n = data.ncon
        con = data.contact
        geom = con.geom[:n]
        is_held = self.held[geom]
        if not is_held.any():  # most frames: the held object is near nothing
            return _NO_ROWS
        keep = (is_held[:, 0] ^ is_held[:, 1]) & (con.dist[:n] <= max_dist)
        if active_only:
            keep &= con.efc_address[:n] >= 0
        rows = np.flatnonzero(keep)
        held_second = is_held[rows, 1]
        # MuJoCo's normal points from geom1 to geom2; flip it so it points into the held one.
        frame_normal = con.frame[rows, :3].reshape(-1, 3)
        normal = np.where(held_second[:, None], frame_normal, -frame_normal)
        partner = np.where(held_second, geom[rows, 0], geom[rows, 1]).astype(int)
        return rows, con.pos[rows].reshape(-1, 3).copy(), normal, partner

    def _touching(self, data: mujoco.MjData) -> tuple:
        """Active contacts of the stepped ``data``, with their forces."""
        rows, pos, normal, partner = self._rows(data, self.gap, active_only=True)
        f_n = np.empty(rows.size)
        f_t = np.empty(rows.size)
        for k, i in enumerate(rows):
            mujoco.mj_contactForce(self.model, data, int(i), self._force)
            f_n[k] = self._force[0]
            f_t[k] = np.hypot(self._force[1], self._force[2])
        return pos, normal, partner, f_n, f_t

    def _near(self, data: mujoco.MjData, touching_partners: np.ndarray) -> tuple:
        """Contacts within the tolerance of partners not touched now, force 0.

        Collision detection runs on a scratch copy of the pose with the held geoms' margin
        raised for that one call, so the stepped model and data are left as they were.
        """
        m, s, idx = self.model, self._scratch, self.held_geoms
        s.qpos[:] = data.qpos
        s.mocap_pos[:] = data.mocap_pos
        s.mocap_quat[:] = data.mocap_quat
        mujoco.mj_kinematics(m, s)
        # Most frames the held object is farther than the tolerance from every partner; a
        # bound on each pair's distance, cheaper than collision detection, shows it.
        maybe = np.flatnonzero(self._bounds.lower_bound(s) < self.tolerance)
        if maybe.size == 0:
            return _NO_CONTACTS
        saved = m.geom_margin[idx].copy()
        try:
            m.geom_margin[idx] = self.tolerance
            mujoco.mj_collision(m, s)
        finally:
            m.geom_margin[idx] = saved
        _, pos, normal, partner = self._rows(s, self.tolerance, active_only=False)
        touched = set(touching_partners.tolist())  # a set: np.isin costs ~50 us per call
        fresh = np.array([p not in touched for p in partner.tolist()], dtype=bool)
        pos, normal, partner = pos[fresh], normal[fresh], partner[fresh]
        # MuJoCo's box-box collider misses some pairs a few 0.1 mm apart; the distance query
        # finds them (one nearest point per pair, as a separated pair has no manifold).
        seen = touched | set(partner.tolist())
        extra_pos, extra_normal, extra_partner = [], [], []
        for k in maybe.tolist():  # no distance query for the pairs the bound rules out
            held, other = self._partners[k]
            if other in seen:
                continue
            dist = mujoco.mj_geomDistance(m, s, held, other, self.tolerance, self._fromto)
            if dist >= self.tolerance:  # it returns distmax when farther
                continue
            on_held, on_other = self._fromto[:3], self._fromto[3:]
            direction = on_held - on_other
            if np.linalg.norm(direction) < 1e-9:
                direction = s.geom_xpos[held] - s.geom_xpos[other]
            extra_pos.append((on_held + on_other) / 2)
            extra_normal.append(direction / max(np.linalg.norm(direction), 1e-12))
            extra_partner.append(other)
            seen.add(other)
        if extra_partner:
            pos = np.concatenate([pos, np.array(extra_pos)])
            normal = np.concatenate([normal, np.array(extra_normal)])
            partner = np.concatenate([partner, np.array(extra_partner, int)])
        zeros = np.zeros(len(partner))
        return pos, normal, partner, zeros, zeros


def contact_map(contacts: ContactSet, height: int, width: int, occluded: bool = True) -> np.ndarray:
    """(H, W) uint8 binary map, 1 at the nearest pixel of each in-image contact.

    With ``occluded=False`` only visible contacts are drawn.
    """
    mask = contacts.in_image if occluded else contacts.visible
    return pixel_map(contacts.pixel[mask], height, width)


def pixel_map(uv: np.ndarray, height: int, width: int) -> np.ndarray:
    """(H, W) uint8 binary map, 1 at the nearest pixel of each ``(u, v)`` (clipped to the image)."""
    out = np.zeros((height, width), dtype=np.uint8)
    if len(uv):
        pix = np.clip(np.rint(uv).astype(int), 0, (width - 1, height - 1))
        out[pix[:, 1], pix[:, 0]] = 1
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
    out = np.zeros(binary_map.shape, np.float32)
    if not np.count_nonzero(binary_map):  # most frames: skip the blur (4x cheaper than any())
        return out
    # Row and column reductions, not np.nonzero: 20x cheaper on a whole frame.
    rows = np.flatnonzero(binary_map.any(axis=1))
    cols = np.flatnonzero(binary_map[rows[0] : rows[-1] + 1].any(axis=0))
    # Blur only the window the contacts' kernels reach (OpenCV's float kernel for sigma
    # spans 4 sigma on each side): the same values as blurring the whole frame, where the
    # rest is zeros, at a fraction of the cost. At the image's edges the window ends
    # where the image does, so the border is reflected as it would be for the full frame.
    reach = int(np.ceil(4 * sigma)) + 2
    h, w = binary_map.shape
    r0, r1 = max(rows[0] - reach, 0), min(rows[-1] + reach + 1, h)
    c0, c1 = max(cols[0] - reach, 0), min(cols[-1] + reach + 1, w)
    window = np.ascontiguousarray(binary_map[r0:r1, c0:c1], dtype=np.float32)
    blurred = cv2.GaussianBlur(window, (0, 0), sigma)
    out[r0:r1, c0:c1] = np.minimum(blurred / _blur_peak(float(sigma)), 1.0)
    return out
