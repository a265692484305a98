"""Scripted, contact-guided baselines for the task environments.

The policies see only what a real robot could: ``obs["proprio"]`` (joint state, EE pose),
``obs["task"]`` (noisy task estimates), the geometry of the object they hold, and a
*contact signal*: an (N, 3) array of world-frame contact points of the held object this
frame. Where the contact points come from is a plug-in (a callable ``contact_fn(obs, info)``):

* :func:`ground_truth_contacts` reads the simulator's ``info["contacts"]``;
* any perception model can be adapted the same way, e.g. a predicted contact heatmap
  back-projected with the depth image (:func:`contacts_from_heatmap`).

Run ``python -m policies.scripted --task book --seeds 20`` (``book-gentle``,
``book-no-slide``, ``push``, ``poke``) to measure success rates; ``--contact none`` runs a policy
blind, ``--task-config max_slide=0.04`` changes fields of the task's config.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import mujoco
import numpy as np

from contact_gym.camera import backproject
from contact_gym.config_checks import check_values
from contact_gym.config_overrides import parse_overrides, with_overrides
from contact_gym.envs.contact_panda import PROPRIO_SLICES

ContactFn = Callable[[dict, dict], np.ndarray]


# ---------------------------------------------------------------------- contact signals
def ground_truth_contacts(obs: dict, info: dict, min_force: float = 0.2) -> np.ndarray:
    """(N, 3) world positions of the held object's simulated contacts above ``min_force``."""
    contacts = info.get("contacts")
    if contacts is None or len(contacts) == 0:
        return np.zeros((0, 3))
    return np.asarray(contacts.pos_world)[np.asarray(contacts.force_normal) >= min_force]


def observed_contacts(obs: dict, info: dict) -> np.ndarray:
    """(N, 3) world points of ``obs["contact_points"]`` (an
    :class:`~contact_gym.wrappers.Im2ContactObservation`'s top-K rows) with positive score:
    the contact signal an agent is given, from ground truth or a perception model."""
    rows = np.asarray(obs["contact_points"], dtype=float).reshape(-1, 6)
    return rows[rows[:, 2] > 0, 3:6]


def contacts_from_heatmap(
    heatmap: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    T_cam_world: np.ndarray,
    threshold: float = 0.5,
) -> np.ndarray:
    """Back-project the pixels of a contact heatmap above ``threshold`` to world points.

    ``depth`` is the depth image (metres along the camera z axis, 0 = no return); pixels
    without a depth return are dropped. A predicted heatmap from a perception model thus
    becomes the same contact signal as :func:`ground_truth_contacts`.
    """
    v, u = np.nonzero((heatmap >= threshold) & (depth > 0))
    if u.size == 0:
        return np.zeros((0, 3))
    return backproject(np.column_stack([u, v]), depth[v, u], K, T_cam_world)


# ---------------------------------------------------------------------- book insertion
class _TargetPolicy:
    """Integrates the commanded EE target: ``_move_to`` steps it toward a goal at a bounded
    speed and returns the step as the frame action (the env's displacement of the target)."""

    target: np.ndarray | None
    max_step: float

    def sync_target(self, env) -> None:
        """Take ``env``'s commanded EE target as its own: when another policy acts and this
        one only labels the frames (DAgger, :mod:`policies.imitation`), the target moved
        by the other's actions, not by this one's."""
        base = env.unwrapped
        self.target = base.controller.target_pos(base.data).astype(float)

    def absorb(self, delta: np.ndarray) -> None:
        """The env moved the target by ``delta`` more than this policy's last action (a
        residual agent's correction, :class:`policies.residual.ResidualAction`): move the
        integrated target with it, so that it stays where the env's is."""
        if self.target is not None:
            self.target = self.target + np.asarray(delta, dtype=float)

    def _move_to(self, goal: np.ndarray, speed) -> np.ndarray:
        delta = np.clip(goal - self.target, -np.asarray(speed), np.asarray(speed))
        delta = np.clip(delta, -self.max_step, self.max_step)
        self.target = self.target + delta
        return delta.astype(np.float32)


@dataclass
class BookPolicyConfig:
    """Gains and thresholds of :class:`BookInsertionPolicy` (metres per frame, metres).

    Attributes
    ----------
    hover:
        Height of the book bottom above the row top while aligning, m.
    approach_speed, descend_speed, insert_speed:
        Target speeds of aligning (xy), descending to the row and inserting, m/frame.
        Descending at 16 mm/frame the touch is missed (NoSlide, seeds 0-99: 40 successes
        against 98 at 12 mm).
    search_speed:
        Sliding speed of the y search along the row's top, m/frame. With a dropping time
        of ~0.05 s under ``press`` the book is caught by a gap of 3 mm clearance up to
        ~6 mm/frame.
    press:
        How far below the felt surface the target is held while searching, m (x400 N/m:
        a light ~4 N press that lets the book drop when it is over the gap).
    search_step:
        Growth of the search sweep's half-width per reversal, m.
    align_tol:
        xy distance of the EE to the aim point that ends aligning, m.
    drop_margin:
        The book counts as in the gap when its bottom is this far below the row top, m.
    contact_band:
        Contacts within this height of the row top count as on top of the row, m.
    stall_lag:
        Without a contact signal, the book counts as resting on the row when the EE stays
        this far above its descending target and went down less than ``stall_motion`` in the
        last frame, m (the proprioceptive fallback; the EE lags its target by about as much
        while it descends freely).
    stall_motion:
        See ``stall_lag``, m.
    side_hint:
        Use where the contacts are: when the book rests on the row with the middle of its
        contacts' y range more than ``side_fraction`` of its half thickness to one side of
        its centre, its bottom is supported on that side only (by the neighbour of the
        gap, up to that book's edge), so the gap is on the other side: slide that way
        instead of sweeping. Without contact points (blind) there is no hint and the
        policy sweeps. Off by default: on BookInsertion with 2 cm estimate noise and 5 s
        episodes it did not help (80 % vs 82 % without it over 100 seeds): MuJoCo reports
        either end of the supported span, and sliding tilts the book.
    side_fraction:
        See ``side_hint``.
    side_memory:
        Frames of contacts pooled for the side hint. A book resting on a neighbour's edge
        rocks: MuJoCo reports the contacts at one end of the supported span or at the other
        from frame to frame, so one frame alone can point either way.
    read_edge:
        Read the gap from where the book first touches the row, before any search: set
        straight down on a neighbour's edge, the book is supported from one end of its
        bottom to that edge, so the contacts give the edge (to ~1 mm) and the side of the
        gap; the book is then lifted, moved just past the edge (``edge_margin``) and set
        down again. A lone line of contacts inside the bottom is the edge the book pivots
        on, the gap on the side not felt solid before and nearer the estimate. Contacts
        under both ends (the book on a neighbour's top) show no edge: a probe
        (``probe_step``), then the sweep search.
    end_fraction:
        Contacts within this fraction of the half thickness from an end of the bottom are
        at that end (``read_edge``).
    aim_lift, aim_speed, aim_tol:
        The lift before moving over the read gap: the EE target starts ``aim_lift`` above
        the felt row top and the book counts as off the row once the EE is half that above
        it (m); the speed of the move (m/frame); how close the EE must be to the aim before
        it sets the book down (m).
    max_reads:
        Touches read before the policy falls back on the sweep search.
    probe_step:
        ``read_edge``: when a touch shows no edge (the book set down on a neighbour's top),
        lift it and set it down again this far to one side of the first touch, then as far
        to the other, then twice as far..., reading each touch (m; 0: sweep instead). The
        book's bottom then overlaps the gap at some probe whenever the step is below the
        book's thickness plus the gap's width, and the book does not slide on the row.
    max_probes:
        Probes (``probe_step``) before the policy falls back on the sweep search.
    feel_frames:
        ``read_edge``: frames of a touch whose contacts are pooled before it is read (the
        book keeps pressing meanwhile; 1 reads the first frame alone). 3 frames read the
        same share of seeds right (NoSlide, seeds 0-99: 96 either way; 1,000,000-99: 91
        vs 90) but pressed harder (peak 33.7 N vs 7.6 N) and took longer (on v0 with 4 s
        episodes 80 successes vs 95).
    edge_margin:
        ``read_edge``: the book is set down with its side this far past the felt edge,
        into the gap (m; up to half the smallest clearance).
    max_lift:
        The EE target rises at most this far above the felt row top to lift the book off
        it before moving over an aim (the EE sags below its target under the book), m.
    """

    hover: float = 0.02
    approach_speed: float = 0.02
    descend_speed: float = 0.012
    insert_speed: float = 0.02
    search_speed: float = 0.004
    press: float = 0.01
    search_step: float = 0.02
    align_tol: float = 0.003
    drop_margin: float = 0.008
    contact_band: float = 0.015
    stall_lag: float = 0.012
    stall_motion: float = 0.002
    side_hint: bool = False
    side_fraction: float = 0.1
    side_memory: int = 3
    read_edge: bool = True
    end_fraction: float = 0.25
    aim_lift: float = 0.004
    aim_speed: float = 0.02
    aim_tol: float = 0.001
    max_reads: int = 6
    probe_step: float = 0.03
    max_probes: int = 4
    max_lift: float = 0.04
    edge_margin: float = 0.0015
    feel_frames: int = 1

    def __post_init__(self) -> None:
        check_values(self)  # every number finite


class BookPolicyBase(_TargetPolicy):
    """What a book-insertion policy knows of its task: the held book's geometry, the
    insertion depth, its contact signal and the action bound; subclasses name their gains'
    dataclass (``config_class``) and define ``reset`` and ``act``.

    Parameters
    ----------
    book_size:
        Full extents of the held book (x depth, y thickness, z height), m.
    insert_depth:
        Target depth of the book bottom below the row top, m.
    grasp_offset:
        Height of the book's top edge above the EE site, m.
    contact_fn:
        ``contact_fn(obs, info) -> (N, 3)`` world contact points; default ground truth.
    max_step:
        Per-axis action bound of the env, m/frame.
    config:
        An instance of ``config_class``; its defaults when None.
    """

    config_class: type

    def __init__(
        self,
        book_size: tuple[float, float, float] = (0.15, 0.03, 0.2),
        insert_depth: float = 0.08,
        grasp_offset: float = 0.0,
        contact_fn: ContactFn = ground_truth_contacts,
        max_step: float = 0.02,
        config: Any = None,
    ):
        self.book_size = np.asarray(book_size, float)
        self.insert_depth = float(insert_depth)
        self.hang = float(self.book_size[2] - grasp_offset)
        self.contact_fn = contact_fn
        self.max_step = float(max_step)
        self.cfg = config or self.config_class()
        self.reset()

    @classmethod
    def for_env(cls, env, **kwargs):
        """A policy using the task geometry of a BookInsertionEnv (what the robot knows)."""
        base = env.unwrapped
        tc = base.task_cfg
        bound = float(base.action_space.high[0])
        return cls(tc.book_size, tc.insert_depth, tc.grasp_offset, max_step=bound, **kwargs)

    def bottom_centre(self, ee: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """World centre of the book's bottom face (m) from the EE position and quaternion
        (w, x, y, z; world frame), as the policy reads them from proprioception: the book
        hangs ``hang`` below the EE along EE z.

        Sliding on the row tilts the book, so its bottom is not straight below the EE.
        """
        rot = np.empty(9)
        mujoco.mju_quat2Mat(rot, quat / max(np.linalg.norm(quat), 1e-12))
        return ee + self.hang * rot.reshape(3, 3)[:, 2]

    def reset(self) -> None:
        raise NotImplementedError

    def act(self, obs: dict, contacts: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def __call__(self, obs: dict, info: dict) -> np.ndarray:
        return self.act(obs, self.contact_fn(obs, info))


class BookInsertionPolicy(BookPolicyBase):
    """Contact-guided book insertion.

    1. *align*: bring the book above the estimated gap (``obs["task"]``), ``hover`` above
       the row;
    2. *descend* slowly until the book touches the row's top (contact points at the row's
       top height; or, without contacts, the EE stalling above its target);
    3. *feel* and *aim* (``read_edge``, with contacts): pooled over ``feel_frames``, where
       the book is supported says where the gap's edge is and on which side the gap lies
       (:meth:`gap_from_touch`); lift the book off the row, move it beside the edge and
       set it down, reading again if it lands on the row. A touch that shows no edge (the
       book on a neighbour's top) sends it ``probe_step`` to one side, then to the other;
    4. *search* (when no touch showed an edge, or without contacts): keep a light press on
       the row and slide along y in a sweep of growing half-width about the estimate; the
       book drops when it passes over the gap;
    5. *insert*: once the bottom is below the row top, comply laterally (the target follows
       the EE, so the gap's sides centre the book) and push down to the insertion depth.

    Parameters are :class:`BookPolicyBase`'s; ``config`` is a :class:`BookPolicyConfig`.
    """

    config_class = BookPolicyConfig

    def reset(self) -> None:
        self.phase = "align"
        self.target: np.ndarray | None = None  # the commanded EE target, integrated
        self.surface_z = 0.0
        self.sweep_center = 0.0
        self.sweep_dir = 1.0
        self.sweep_half = self.cfg.search_step
        self._recent: list[np.ndarray] = []  # contact y minus bottom y, per recent frame
        self.prev_z: float | None = None  # EE height of the last frame
        self.aim = 0.0  # y of the gap centre read from a touch (read_edge)
        self.aim_reached = False
        self.reads = 0
        self.probes = 0
        self.lift_z = 0.0  # EE target height while moving over an aim (read_edge)
        self.solid: list[tuple[float, float]] = []  # y spans of the row felt under the bottom
        self._felt: list[np.ndarray] = []  # contact y minus bottom y, per frame of a touch
        self.probe_origin: float | None = None  # y of the bottom's centre at the first touch

    def act(self, obs: dict, contacts: np.ndarray) -> np.ndarray:
        """Action for this frame from the observation and the (N, 3) contact points."""
        cfg = self.cfg
        ee = np.asarray(obs["proprio"][PROPRIO_SLICES["ee_pos"]], float)
        gap_x, gap_y, _gap_w, top = (float(v) for v in obs["task"])
        if self.target is None:
            self.target = ee.copy()
        bottom_z = ee[2] - self.hang
        contacts = np.asarray(contacts, float).reshape(-1, 3)
        touching = bool(np.any(np.abs(contacts[:, 2] - top) < cfg.contact_band))

        went_down = np.inf if self.prev_z is None else self.prev_z - ee[2]
        self.prev_z = float(ee[2])
        if self.phase != "insert" and bottom_z < top - cfg.drop_margin:
            self.phase = "insert"
        if self.phase == "align":
            goal = np.array([gap_x, gap_y, top + cfg.hover + self.hang])
            speed = np.array([cfg.approach_speed, cfg.approach_speed, cfg.descend_speed])
            if np.linalg.norm(ee[:2] - goal[:2]) < cfg.align_tol and abs(ee[2] - goal[2]) < 0.005:
                self.phase = "descend"
            return self._move_to(goal, speed)
        if self.phase == "descend":
            stalled = ee[2] - self.target[2] > cfg.stall_lag and went_down < cfg.stall_motion
            if not (touching or stalled):
                goal = np.array([gap_x, gap_y, top - self.insert_depth + self.hang])
                return self._move_to(goal, np.array([0.002, 0.002, cfg.descend_speed]))
            self.phase = "search"
            self.surface_z = ee[2]
            self.sweep_center = gap_y
            self.sweep_half = cfg.search_step
            if touching:
                self._feel()
        if self.phase == "feel":
            # Pool the touch over a few frames: a book resting on the row rocks, and MuJoCo
            # reports contacts at one end of the supported span or at the other.
            quat = np.asarray(obs["proprio"][PROPRIO_SLICES["ee_quat"]], float)
            bottom_y = float(self.bottom_centre(ee, quat)[1])
            on_top = contacts[np.abs(contacts[:, 2] - top) < cfg.contact_band]
            self._felt.append(on_top[:, 1] - bottom_y)
            if len(self._felt) < cfg.feel_frames:
                goal = np.array([gap_x, self.target[1], min(self.surface_z, ee[2]) - cfg.press])
                return self._move_to(goal, np.array([0.002, 0.0, cfg.descend_speed]))
            felt_y = np.concatenate(self._felt) + bottom_y
            felt = np.column_stack([np.full_like(felt_y, gap_x), felt_y, np.full_like(felt_y, top)])
            self.phase = "search"
            self._read_gap(obs, ee, felt)
        if self.phase == "aim":
            if not self.aim_reached and abs(ee[1] - self.aim) > cfg.aim_tol:
                # Lifted off the row: sliding would drag the book behind its target.
                # Lift first: moving along y while the book still touches the row drags it.
                # The EE sags below its target under the book's weight, so the target
                # rises on until the EE is up (a light touch reports no contact).
                lifted = ee[2] > self.surface_z + cfg.aim_lift / 2.0
                if not lifted:
                    ceiling = self.surface_z + cfg.max_lift
                    self.lift_z = min(max(self.lift_z, self.target[2] + self.max_step), ceiling)
                else:  # up: hold the target where it lifted the book, no higher
                    self.lift_z = min(self.lift_z, float(self.target[2]))
                goal = np.array([gap_x, self.aim, self.lift_z])
                lateral = cfg.aim_speed if lifted and not touching else 0.0
                speed = np.array([0.002, lateral, self.max_step])
                return self._move_to(goal, speed)
            if not self.aim_reached:
                # Over the aim: set the book down from where it is, not from the lift.
                self.target[2] = min(self.target[2], ee[2])
            self.aim_reached = True
            landed = touching and bottom_z > top - cfg.aim_lift
            if landed and ee[2] - self.target[2] > cfg.aim_lift:
                # Set down on the row again (not in the gap): read this touch too.
                self.phase = "search"
                self.surface_z = ee[2]
                self.sweep_center = float(self.target[1])
                self._feel()
                return np.zeros(3, np.float32)  # hold; the touch is felt from next frame
            if self.phase == "aim":
                goal = np.array([gap_x, self.aim, top - self.insert_depth + self.hang])
                return self._move_to(goal, np.array([0.002, 0.002, cfg.descend_speed]))
        if self.phase == "search":
            hint = 0.0
            if cfg.side_hint:
                quat = np.asarray(obs["proprio"][PROPRIO_SLICES["ee_quat"]], float)
                hint = self._gap_side(contacts, self.bottom_centre(ee, quat), top)
            if hint:
                # Restart the sweep from here, heading to the open side.
                self.sweep_dir, self.sweep_center = hint, float(self.target[1])
                self.sweep_half = cfg.search_step
            edge = self.sweep_center + self.sweep_dir * self.sweep_half
            if (edge - self.target[1]) * self.sweep_dir <= 0:
                self.sweep_dir = -self.sweep_dir
                self.sweep_half += cfg.search_step
            goal = np.array(
                [
                    gap_x,
                    self.target[1] + self.sweep_dir * cfg.search_speed,
                    min(self.surface_z, ee[2]) - cfg.press,
                ]
            )
            return self._move_to(goal, np.array([0.002, cfg.search_speed, cfg.descend_speed]))
        # insert: comply laterally (the target follows the EE), push down to the depth.
        comply = ee[:2] + 0.5 * (self.target[:2] - ee[:2])
        goal = np.array([*comply, top - self.insert_depth - 0.01 + self.hang])
        return self._move_to(goal, np.array([0.005, 0.005, cfg.insert_speed]))

    def _feel(self) -> None:
        """Start reading a touch (phase ``feel``), if touches are read at all."""
        if self.cfg.read_edge and self.reads < self.cfg.max_reads:
            self.phase, self._felt = "feel", []

    def _read_gap(self, obs: dict, ee: np.ndarray, contacts: np.ndarray) -> None:
        """``read_edge``: aim at the gap this touch shows (phase ``aim``), if it shows one."""
        if not self.cfg.read_edge or self.reads >= self.cfg.max_reads:
            return
        self.reads += 1
        _gap_x, gap_y, gap_w, top = (float(v) for v in obs["task"])
        quat = np.asarray(obs["proprio"][PROPRIO_SLICES["ee_quat"]], float)
        bottom_y = float(self.bottom_centre(ee, quat)[1])
        aim = self.gap_from_touch(contacts, bottom_y, top, gap_y, gap_w, self.solid)
        if aim is None:
            half = self.book_size[1] / 2.0
            self.solid.append((bottom_y - half, bottom_y + half))
        if self.probe_origin is None:
            self.probe_origin = bottom_y
        if aim is None and self.cfg.probe_step > 0 and self.probes < self.cfg.max_probes:
            # Alternate sides, one step further every second probe: +1, -1, +2, -2 steps.
            self.probes += 1
            reach = (self.probes + 1) // 2 * self.cfg.probe_step
            aim = self.probe_origin + (reach if self.probes % 2 else -reach)
        if aim is not None:
            self.phase, self.aim, self.aim_reached = "aim", aim, False
            # The target was pressed below the row: start the lift from the book's height.
            self.target[2] = max(self.target[2], ee[2])
            self.lift_z = self.surface_z + self.cfg.aim_lift

    def gap_from_touch(
        self,
        contacts: np.ndarray,
        bottom_y: float,
        top: float,
        gap_y: float,
        gap_w: float,
        solid: Sequence[tuple[float, float]] = (),
    ) -> float | None:
        """World y of the gap's centre from the contacts of a book set down on the row.

        ``bottom_y``: y of the centre of the book's bottom; ``gap_y``, ``gap_w``: the noisy
        estimates of ``obs["task"]``; ``solid``: (low, high) y spans where earlier touches
        felt the row under the whole bottom (no gap there). None when the contacts show no
        edge (none on the row's top, or under both ends of the bottom)."""
        on_top = contacts[np.abs(contacts[:, 2] - top) < self.cfg.contact_band]
        if len(on_top) == 0:
            return None
        rel = on_top[:, 1] - bottom_y
        lo, hi = float(rel.min()), float(rel.max())
        half = self.book_size[1] / 2.0
        tol = self.cfg.end_fraction * half
        at_plus, at_minus = hi > half - tol, lo < -half + tol
        if at_plus and at_minus:
            return None  # on a neighbour's top
        # The book goes beside the felt edge, not to the gap's centre: the estimated width
        # is noisier than a tight gap's clearance.
        reach = half + self.cfg.edge_margin
        if at_plus:  # supported from the +y end to the edge at lo: the gap is on its -y side
            return bottom_y + lo - reach
        if at_minus:
            return bottom_y + hi + reach
        # The book pivots on the edge: the gap lies on one side of it, not where the row was
        # felt solid, and nearer the estimate.
        edge = bottom_y + 0.5 * (lo + hi)

        def is_open(side: float) -> bool:
            g_lo, g_hi = sorted((edge, edge + side * gap_w))
            return all(min(b, g_hi) - max(a, g_lo) < tol for a, b in solid)

        sides = [side for side in (-1.0, 1.0) if is_open(side)] or [-1.0, 1.0]
        centre = min(sides, key=lambda side: abs(edge + side * gap_w / 2.0 - gap_y))
        return edge + centre * reach

    def _gap_side(self, contacts: np.ndarray, bottom: np.ndarray, top: float) -> float:
        """+1 / -1: the y direction of the gap judged from one-sided contacts; 0: no hint.

        ``bottom`` is the world centre of the book's bottom face. Pools the contacts of the
        last ``side_memory`` frames (relative to the bottom centre of their frame)."""
        on_top = contacts[np.abs(contacts[:, 2] - top) < self.cfg.contact_band]
        self._recent = [*self._recent, on_top[:, 1] - float(bottom[1])][-self.cfg.side_memory :]
        pooled = np.concatenate(self._recent)
        if len(on_top) == 0 or len(pooled) == 0:
            return 0.0
        # The middle of the supported span, not the mean of the points: MuJoCo reports a
        # varying number of points along it.
        offset = 0.5 * float(pooled.min() + pooled.max())
        if abs(offset) < self.cfg.side_fraction * self.book_size[1] / 2.0:
            return 0.0
        return -float(np.sign(offset))


def no_contacts(obs: dict, info: dict) -> np.ndarray:
    """The blind contact signal: never any contact point (proprioception only)."""
    return np.zeros((0, 3))


# ---------------------------------------------------------------------- tool pushing
@dataclass
class PushPolicyConfig:
    """Gains of :class:`ToolPushPolicy` (metres, metres per frame).

    Attributes
    ----------
    push_height:
        Tool tip height above the table while pushing, m.
    safe_clearance:
        Tip height above the tallest possible object while moving around it, m.
    standoff:
        Extra distance of the pre-push point beyond the object's largest half width, m.
    move_speed, push_speed:
        Speeds of repositioning and of pushing, m/frame.
    lateral_gain:
        Fraction of the lateral error of the tip (off the object-goal line) corrected per
        frame while pushing.
    max_push_angle:
        Angle between tip->object and object->goal beyond which the tool repositions, rad.
    smoothing:
        Weight of the newest object estimate in its exponential moving average.
    stop_distance:
        Object-goal distance at which the push stops, m.
    """

    push_height: float = 0.015
    safe_clearance: float = 0.03
    standoff: float = 0.02
    move_speed: float = 0.02
    push_speed: float = 0.008
    lateral_gain: float = 0.5
    max_push_angle: float = 0.6
    smoothing: float = 0.5
    stop_distance: float = 0.01

    def __post_init__(self) -> None:
        check_values(self)  # every number finite


class ToolPushPolicy(_TargetPolicy):
    """Push with a stick: go around (above) the object to the pre-push point behind it on the
    goal line, lower the tip, push along the line while correcting the tip's lateral offset,
    and reposition when the object slides off the tip.

    Uses ``obs["task"]`` (goal, noisy object estimate), ``obs["proprio"]`` and the known
    tool and object-size bounds; contacts are not needed (``contact_fn`` is accepted for a
    uniform interface and only reported in :attr:`last_contacts`).
    """

    def __init__(
        self,
        tool_length: float = 0.14,
        tool_half_width: float = 0.01,
        object_half_width: float = 0.04,
        object_max_height: float = 0.07,
        contact_fn: ContactFn = ground_truth_contacts,
        max_step: float = 0.02,
        config: PushPolicyConfig | None = None,
    ):
        self.tool_length = tool_length
        self.tool_half_width = tool_half_width
        self.object_half_width = object_half_width
        self.object_max_height = object_max_height
        self.contact_fn = contact_fn
        self.max_step = max_step
        self.cfg = config or PushPolicyConfig()
        self.reset()

    @classmethod
    def for_env(cls, env, **kwargs) -> ToolPushPolicy:
        base = env.unwrapped
        tc = base.task_cfg
        return cls(
            tool_length=base.tool_length,
            tool_half_width=0.5 * max(tc.tool_size[:2]),
            object_half_width=0.5 * tc.object_width_range[1],
            object_max_height=tc.object_height_range[1],
            max_step=float(base.action_space.high[0]),
            **kwargs,
        )

    def reset(self) -> None:
        self.phase = "approach"
        self.target: np.ndarray | None = None
        self.obj: np.ndarray | None = None
        self.last_contacts = np.zeros((0, 3))

    def act(self, obs: dict, contacts: np.ndarray) -> np.ndarray:
        cfg = self.cfg
        self.last_contacts = contacts
        ee = np.asarray(obs["proprio"][PROPRIO_SLICES["ee_pos"]], float)
        task = np.asarray(obs["task"], float)
        goal, est = task[:2], task[2:4]
        self.obj = est if self.obj is None else self.obj + cfg.smoothing * (est - self.obj)
        if self.target is None:
            self.target = ee.copy()
        tip = ee - np.array([0.0, 0.0, self.tool_length])
        to_goal = goal - self.obj
        dist = float(np.linalg.norm(to_goal))
        if dist < cfg.stop_distance:
            return self._move_to(self.target, 0.0)  # hold
        d = to_goal / dist
        reach = self.object_half_width + self.tool_half_width + cfg.standoff
        pre = self.obj - d * reach
        safe_z = self.object_max_height + cfg.safe_clearance + self.tool_length
        push_z = cfg.push_height + self.tool_length
        rel = self.obj - tip[:2]
        angle = np.arccos(np.clip(rel @ d / max(np.linalg.norm(rel), 1e-9), -1.0, 1.0))

        if self.phase == "push" and (
            angle > cfg.max_push_angle or np.linalg.norm(rel) > reach + 0.03
        ):
            self.phase = "approach"
        if self.phase == "approach":
            near = np.linalg.norm(tip[:2] - pre) < 0.01
            if near and tip[2] < cfg.push_height + 0.01:
                self.phase = "push"
            elif near:  # above the pre-push point: go down
                return self._move_to(np.array([*pre, push_z]), cfg.move_speed)
            elif tip[2] < self.object_max_height + cfg.safe_clearance - 0.01 and (
                np.linalg.norm(rel) < reach + 0.04
            ):
                # Low and close to the object but not behind it: lift first.
                return self._move_to(np.array([*self.target[:2], safe_z]), cfg.move_speed)
            else:
                z = safe_z if np.linalg.norm(rel) < reach + 0.04 else max(push_z, self.target[2])
                return self._move_to(np.array([*pre, z]), cfg.move_speed)
        # push: along the object-goal line, correcting the tip's offset from that line.
        want = self.obj - d * min(np.linalg.norm(rel), reach)
        err = want - tip[:2]
        lateral = err - (err @ d) * d
        speed = min(cfg.push_speed, dist)
        step_xy = speed * d + cfg.lateral_gain * lateral
        goal_pos = np.array([*(self.target[:2] + step_xy), push_z])
        return self._move_to(goal_pos, cfg.move_speed)

    def __call__(self, obs: dict, info: dict) -> np.ndarray:
        return self.act(obs, self.contact_fn(obs, info))


# ---------------------------------------------------------------------- tool poking
@dataclass
class PokePolicyConfig:
    """Gains of :class:`ToolPokePolicy` (metres, metres per frame).

    Attributes
    ----------
    descend_speed:
        Lowering speed of the EE target until the stick touches, m/frame.
    move_speed:
        x-y speed of a correction hop, m/frame.
    hop:
        Lift of the tip above the felt table height during a correction hop, m.
    press:
        How far below the felt table height the target is held while pressing, m
        (x400 N/m: a ~4 N press).
    tolerance:
        Contact-to-mark x-y distance below which the policy stops correcting and presses, m.
    stall_lag:
        Without a contact signal, the stick counts as touching when the EE stays this far
        above its descending target and went down less than ``stall_motion`` in the last
        frame, m (the proprioceptive fallback).
    stall_motion:
        See ``stall_lag``, m.
    """

    descend_speed: float = 0.01
    move_speed: float = 0.02
    hop: float = 0.015
    press: float = 0.01
    tolerance: float = 0.006
    stall_lag: float = 0.02
    stall_motion: float = 0.002

    def __post_init__(self) -> None:
        check_values(self)  # every number finite


class ToolPokePolicy(_TargetPolicy):
    """Touch, see where, correct: press a held stick's tip onto the mark of ToolPoke-v0.

    1. *descend* with the EE above the mark until the stick touches the table (contact
       points on the table; without contacts, the EE stalling above its target);
    2. where the contacts are is where the tip is: if that is more than ``tolerance`` from
       the mark, *hop* (lift the tip by ``hop``, shift the EE by the mark-contact offset,
       descend again);
    3. *press* lightly and hold still.

    Blind (no contact points) it cannot know where the tip is: it presses where the EE is
    above the mark, which succeeds only when the in-hand tilt happens to put the tip there.
    """

    def __init__(
        self,
        contact_fn: ContactFn = ground_truth_contacts,
        max_step: float = 0.02,
        config: PokePolicyConfig | None = None,
    ):
        self.contact_fn = contact_fn
        self.max_step = max_step
        self.cfg = config or PokePolicyConfig()
        self.reset()

    @classmethod
    def for_env(cls, env, **kwargs) -> ToolPokePolicy:
        return cls(max_step=float(env.unwrapped.action_space.high[0]), **kwargs)

    def reset(self) -> None:
        self.phase = "descend"
        self.target: np.ndarray | None = None
        self.aim: np.ndarray | None = None  # where the EE should be above the table (x-y)
        self.surface_z = 0.0  # EE height at which the stick touched
        self.prev_z: float | None = None

    def act(self, obs: dict, contacts: np.ndarray) -> np.ndarray:
        cfg = self.cfg
        ee = np.asarray(obs["proprio"][PROPRIO_SLICES["ee_pos"]], float)
        mark = np.asarray(obs["task"][:2], float)
        if self.target is None:
            self.target, self.aim = ee.copy(), mark.copy()
        contacts = np.asarray(contacts, float).reshape(-1, 3)
        on_table = contacts[contacts[:, 2] < 0.01]
        went_down = np.inf if self.prev_z is None else self.prev_z - ee[2]
        self.prev_z = float(ee[2])
        stalled = ee[2] - self.target[2] > cfg.stall_lag and went_down < cfg.stall_motion
        if self.phase == "descend":
            if len(on_table) == 0 and not stalled:
                goal = np.array([*self.aim, self.target[2] - cfg.descend_speed])
                speed = np.array([cfg.move_speed, cfg.move_speed, cfg.descend_speed])
                return self._move_to(goal, speed)
            self.surface_z = ee[2]
            self.phase = "press"
        if self.phase == "press" and len(on_table):
            offset = mark - on_table[:, :2].mean(axis=0)
            if np.linalg.norm(offset) > cfg.tolerance:
                self.aim = ee[:2] + offset
                self.phase = "hop"
        if self.phase == "hop":
            lifted = self.surface_z + cfg.hop
            if np.linalg.norm(self.target[:2] - self.aim) > 1e-4 or ee[2] < lifted - 0.005:
                return self._move_to(np.array([*self.aim, lifted]), cfg.move_speed)
            self.phase = "descend"
            return self._move_to(self.target, 0.0)
        return self._move_to(
            np.array([*self.aim, self.surface_z - cfg.press]),
            np.array([cfg.move_speed, cfg.move_speed, cfg.descend_speed]),
        )

    def __call__(self, obs: dict, info: dict) -> np.ndarray:
        return self.act(obs, self.contact_fn(obs, info))


#: The scripted baseline of each task env id (each has ``for_env(env, contact_fn=...)``).
SCRIPTED_POLICIES: dict[str, type] = {
    "BookInsertion-v0": BookInsertionPolicy,
    "BookInsertionGentle-v0": BookInsertionPolicy,
    "BookInsertionNoSlide-v0": BookInsertionPolicy,
    "ToolPush-v0": ToolPushPolicy,
    "ToolPoke-v0": ToolPokePolicy,
}


# ---------------------------------------------------------------------- evaluation
def run_episode(env, policy, seed: int, max_steps: int | None = None) -> dict:
    """One episode of ``policy(obs, info)``; returns success, steps, return, final info."""
    obs, info = env.reset(seed=seed)
    policy.reset()
    total, steps = 0.0, 0
    terminated = truncated = False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        total += reward
        steps += 1
        if max_steps is not None and steps >= max_steps:
            break
    return {
        "success": bool(info.get("is_success", False)),
        "steps": steps,
        "return": total,
        "info": info,
    }


def evaluate(env, policy, seeds) -> list[dict]:
    return [run_episode(env, policy, int(s)) for s in seeds]


class ScriptedTask(NamedTuple):
    """A ``--task`` of the command line: where its env and registered config live, and
    which scripted policy runs it."""

    module: str  #: its module of contact_gym.envs
    config: str  #: the name there of its registered task config (called for a fresh one)
    maker: str  #: the name there of the function that makes the env
    gentle_timing: bool  #: the module's ``gentle_env_config()`` timing, not the default
    policy: type  #: the scripted policy (its ``for_env``)


TASKS = {
    "book": ScriptedTask(
        "book_insertion", "BookInsertionConfig", "BookInsertionEnv", False, BookInsertionPolicy
    ),
    "book-gentle": ScriptedTask(
        "book_insertion", "gentle_task_config", "make_gentle", True, BookInsertionPolicy
    ),
    "book-no-slide": ScriptedTask(
        "book_insertion", "no_slide_task_config", "make_no_slide", True, BookInsertionPolicy
    ),
    "push": ScriptedTask("tool_push", "ToolPushConfig", "ToolPushEnv", False, ToolPushPolicy),
    "poke": ScriptedTask("tool_poke", "ToolPokeConfig", "ToolPokeEnv", False, ToolPokePolicy),
}


def scripted_env(
    task: str,
    task_overrides: dict[str, str] | None = None,
    episode_seconds: float | None = None,
):
    """The env of ``--task`` (a key of :data:`TASKS`) at 160x120, its registered task
    config with ``task_overrides`` (``FIELD=VALUE`` text, :mod:`contact_gym.config_overrides`;
    ``ValueError`` naming a bad field) and its timing, ``episode_seconds`` long if given."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; tasks: {', '.join(TASKS)}")
    spec = TASKS[task]
    module = importlib.import_module(f"contact_gym.envs.{spec.module}")
    timing = module.gentle_env_config() if spec.gentle_timing else module.default_env_config()
    if episode_seconds is not None:
        timing = dataclasses.replace(timing, episode_seconds=episode_seconds)
    task_config = with_overrides(getattr(module, spec.config)(), task_overrides or {})
    return getattr(module, spec.maker)(
        task_config=task_config, env_config=timing, width=160, height=120
    )


def _main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Success rates of the scripted baselines.")
    parser.add_argument("--task", choices=tuple(TASKS), default="book")
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument(
        "--contact",
        choices=("ground_truth", "none"),
        default="ground_truth",
        help="contact signal of the policy: simulated contacts, or none (proprioception only)",
    )
    parser.add_argument(
        "--side-hint",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="book: slide toward the side without contacts (BookPolicyConfig.side_hint)",
    )
    parser.add_argument(
        "--read-edge",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="book: move straight over the gap that the first touch shows "
        "(BookPolicyConfig.read_edge)",
    )
    parser.add_argument(
        "--policy",
        choices=("scripted", "reactive"),
        default="scripted",
        help="book: this module's BookInsertionPolicy, or policies.reactive.ReactiveBookPolicy "
        "(acts on the current frame and the latest touch; --side-hint and --read-edge do not "
        "apply)",
    )
    parser.add_argument(
        "--episode-seconds", type=float, default=None, help="episode length (default: the task's)"
    )
    parser.add_argument(
        "--task-config",
        nargs="+",
        default=None,
        metavar="FIELD=VALUE",
        help="change fields of the task's config dataclass from the registered one's, e.g. "
        "--task-config max_slide=0.04 (values are Python literals)",
    )
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.first_seed < 0:
        parser.error(
            f"--seeds must be at least 1 and --first-seed at least 0, got {args.seeds} and "
            f"{args.first_seed}"
        )
    if args.episode_seconds is not None and not 0 < args.episode_seconds < np.inf:
        parser.error(f"--episode-seconds {args.episode_seconds}: must be positive and finite")
    contact_fn = ground_truth_contacts if args.contact == "ground_truth" else no_contacts
    try:
        overrides = parse_overrides(args.task_config)
        env = scripted_env(args.task, overrides, args.episode_seconds)
    except ValueError as err:
        parser.error(str(err))
    policy_class = TASKS[args.task].policy
    book = policy_class is BookInsertionPolicy
    if args.policy == "reactive" and not book:
        parser.error(f"--policy reactive acts on the book tasks, not --task {args.task}")
    if args.policy == "reactive" and (args.side_hint or not args.read_edge):
        parser.error(
            "--side-hint and --no-read-edge set BookInsertionPolicy's config; "
            "--policy reactive has neither"
        )
    kwargs = {"contact_fn": contact_fn}
    if args.policy == "reactive":
        from policies.reactive import ReactiveBookPolicy  # it builds on this module

        policy_class = ReactiveBookPolicy
    elif book:
        kwargs["config"] = BookPolicyConfig(side_hint=args.side_hint, read_edge=args.read_edge)
    policy = policy_class.for_env(env, **kwargs)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    t0 = time.time()
    results = evaluate(env, policy, seeds)
    for seed, r in zip(seeds, results, strict=True):
        extra = ""
        if book:
            info = r["info"]
            extra = (
                f"clearance {info['clearance'] * 1000:.1f} mm, "
                f"peak force {info['peak_force']:.1f} N, "
                f"slid {info['slide'] * 100:.1f} cm on the row"
            )
        print(f"seed {seed:3d} success {r['success']!s:5} steps {r['steps']:3d} {extra}")
    n = sum(r["success"] for r in results)
    print(f"{args.task}: {n}/{len(results)} successes ({time.time() - t0:.1f} s)")


if __name__ == "__main__":
    _main()
