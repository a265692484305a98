"""``BookInsertion-v0``: insert a held book into a gap in a row of books, found by contact.

Scene
-----
A shelf board lies on the table at ``x = shelf_x``; on it stands a row of books along the
world y axis (thickness along y, depth along x), all fixed (geom group ``GROUP_FIXTURES``,
partner kind ``"fixture"``). The row has one gap at ``gap_y`` whose width is the held book's
thickness plus a clearance drawn from ``clearance_range`` (a few mm to 2 cm).

The robot holds a book of size ``book_size`` (x depth, y thickness, z height, world axes
with the gripper pointing down) from above: the book hangs below the EE with its top edge
``grasp_offset`` above the EE site, and the fingers close on its thickness. It starts above
the row, ``start_clearance`` above the books' tops, at a y offset from the gap.

Observation
-----------
The base ContactPanda keys plus ``obs["task"]`` (4,) float32, fixed over an episode:
``[gap_x, gap_y, gap_width, row_top_z]`` as a perception system would estimate them, with
Gaussian noise (``gap_y`` with ``gap_y_noise_std``, 1.5 cm by default, so the gap must be
found by contact).

Success, reward, termination
----------------------------
``info["insertion_depth"]`` is how far the centre of the book's bottom face is below the
row's top while it lies inside the gap's footprint (0 elsewhere). The episode succeeds (and
terminates) when the depth reaches ``insert_depth`` with the book upright (tilt below
``success_max_tilt``) and the total extrinsic contact force below ``success_max_force``.
The dense reward is

``- dist_weight * |bottom - goal| - depth_weight * (1 - min(depth / insert_depth, 1))
- force_weight * max(0, F - force_threshold) - limit_penalty * [F > peak_force_limit]
- slide_weight * s - landing_speed_weight * max(0, v - landing_speed) + success_bonus * success``

with ``goal`` the bottom's target point (gap centre, ``insert_depth`` below the top) and
``F`` the summed normal force of the held book's contacts (the limit term only with a
``peak_force_limit``) and ``s`` how far the book's bottom slid on the row's top in the
frame (``info["slide"]`` sums it over the episode; see ``max_slide``) and ``v`` the bottom's
downward speed in a frame that ends just above the row's top or on it (``landing_band``;
0 elsewhere). Every term but the bonus is at
most 0, so no step is worth more than finishing. ``info["failed"]`` tells that the episode
can no longer succeed (a limit crossed); with ``forfeit_depth`` the depth term then pays as
if the book were out of the gap, with ``fail_reward`` every frame pays that constant
instead. (Earlier versions added ``+ depth_weight * min(depth / insert_depth, 1)``
instead: an agent then earned more by holding the book just short of the success depth
than by inserting it, and PPO learnt that; on 4 s episodes its rollout success rate rose
to 0.89, then fell to 0.3 with the book held 6-8 cm deep.)
Episodes truncate after
``episode_seconds`` (10 s = 100 steps at 10 Hz by default).

Action
------
``action_mode="frame"`` only: the EE target displacement over one frame, metres, world
frame, within +-``max_frame_displacement`` per axis.

Versions
--------
``BookInsertion-v0`` is :class:`BookInsertionEnv` with its defaults. ``BookInsertionGentle-v0``
(:func:`make_gentle`) asks for a gentle insertion: the contact force must stay at most
``peak_force_limit`` (40 N) at every frame, not only at the end, and each frame above it
costs ``limit_penalty`` (as much as success is worth); force above 20 N costs five times as
much, the estimate's noise is 2 cm and episodes last 6 s (:func:`gentle_task_config`).
``BookInsertionNoSlide-v0`` (:func:`make_no_slide`) is the gentle variant in which the book
may slide at most ``max_slide`` (2 cm) on the row's top over the whole episode, and each
metre it slides there costs ``slide_weight`` (:func:`no_slide_task_config`): the books of a
real row are loose, and dragging a book across their tops pushes them over. (The row is
still simulated fixed; the rule stands in for what the drag would do.) A sweep along the
row, the search PPO learnt on the other variants, then fails: the gap must be read from
where the book touches, or found by lifting the book and setting it down again.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import mujoco
import numpy as np
from gymnasium import spaces

from contact_gym import control, robot, scene
from contact_gym.config_checks import check_ranges, check_values
from contact_gym.envs.contact_panda import EnvConfig
from contact_gym.envs.task import FrameTaskEnv

SHELF_BODY = "bookshelf"
ROW_BOOK_PREFIX = "shelf_book_"


def default_env_config() -> EnvConfig:
    """Timing of BookInsertion-v0: 10 Hz, 10 s episodes, target box around the shelf."""
    return EnvConfig(
        episode_seconds=10.0,
        action_mode="frame",
        target_low=(0.25, -0.45, 0.05),
        target_high=(0.85, 0.45, 0.8),
    )


@dataclass
class BookInsertionConfig:
    """Task parameters of BookInsertion-v0 (metres, kilograms, newtons, radians).

    Attributes
    ----------
    shelf_x:
        x of the row's centre line (world), m.
    row_half_length:
        The row extends at least this far on each side of the gap, m.
    board_size:
        Full extents of the shelf board (x, z); its y length follows the row, m.
    row_book_depth:
        x extent of the books in the row, m.
    row_book_thickness_range:
        y thickness of each row book, uniform, m.
    row_height_range:
        Height of the row books above the board, uniform per episode (all books alike), m.
    gap_y_range:
        y of the gap's centre, uniform, m.
    clearance_range:
        Gap width minus held book thickness, uniform, m.
    book_size:
        Held book full extents (x depth, y thickness, z height) with the gripper down, m.
    book_mass, book_friction:
        Held book mass (kg) and sliding friction.
    row_friction:
        Sliding friction of the row books and board.
    grasp_offset:
        Height of the held book's top edge above the EE site, m (0: top edge at the TCP).
    start_clearance:
        Range of the book bottom's height above the row top at the start, m.
    start_y_offset:
        Range of the start EE y relative to the true gap centre, m.
    start_x_offset:
        Range of the start EE x relative to ``shelf_x``, m.
    gap_x_noise_std, gap_y_noise_std, gap_width_noise_std, top_noise_std:
        Standard deviations of the per-episode errors of ``obs["task"]``, m.
    insert_depth:
        Depth of the book bottom below the row top that counts as inserted, m.
    success_max_force:
        Success requires the summed extrinsic normal force to be at most this, N.
    success_max_tilt:
        Success requires the book's tilt from vertical to be at most this, rad.
    peak_force_limit:
        If set, success also requires the summed extrinsic normal force to have stayed at
        most this at the end of every frame of the episode so far (``info["peak_force"]``),
        N: pressing the row hard anywhere during the search counts, not only at the end.
        None: only ``success_max_force`` at the success frame.
    limit_penalty:
        Reward subtracted at every frame whose summed extrinsic normal force is above
        ``peak_force_limit`` (unused without a limit). Without it the only cost of crossing
        the limit, beyond the force term, is the success bonus lost many frames later, which
        nothing in the observation shows.
    max_slide:
        If set, success also requires the held book to have slid at most this far on the
        row's top over the episode so far (``info["slide"]``), m: the horizontal path of the
        centre of its bottom face, summed over the frames that end with the book resting on
        the row (a contact with a row book at most ``on_top_band`` below the row's top, and
        the bottom's centre at most ``on_top_band`` below it, i.e. not yet in the gap).
        None: sliding on the row is free.
    slide_weight:
        Reward subtracted per metre slid on the row's top (see ``max_slide``), 1/m.
    on_top_band:
        Height band below the row's top in which the book counts as resting on the row
        (``max_slide``), m.
    landing_speed_weight:
        Reward subtracted per m/s of the held book's downward speed above ``landing_speed``
        in frames that end with the book's bottom at most ``landing_band`` above the row's
        top and at most ``on_top_band`` below it, outside the gap (a landing on the row, or
        a descent just above it), 1/(m/s). The speed is the bottom's drop over the frame
        divided by the frame's duration. 0: no charge. Setting the book down fast can drive
        the force past ``peak_force_limit`` before any contact shows where it lands (Gentle,
        a constant descent onto a row book kept up after the touch: at 2 cm a frame 18-65 N
        in the first touching frame and 50-65 N at the peak, at 1 cm a frame 9-23 N and
        25-27 N), and nothing else in the reward tells that speed from a safe one until the
        limit is crossed.
    landing_speed:
        Downward speed of the book's bottom up to which a landing is free, m/s.
    landing_band:
        Height above the row's top below which the descent speed is charged, m.
    forfeit_depth:
        Once the episode can no longer succeed (``info["failed"]``: the peak force above
        ``peak_force_limit`` or the slide above ``max_slide``), the depth term pays its
        minimum, ``-depth_weight``, however deep the book is. Without it a book pushed or
        slid into the gap past a limit earns the insertion's reward all the same, and the
        limit costs only the success bonus.
    fail_reward:
        Once the episode can no longer succeed (``info["failed"]``), every frame from then
        on, the failing one included, pays this reward instead of the shaped one, whatever
        the agent does (e.g. -4: below any shaped frame that does not cross the force
        limit): crossing a limit then costs what the rest of the episode would have been
        worth. None: the shaped reward goes on.
    dist_weight, depth_weight, force_weight, success_bonus:
        Reward weights (per m, per unit of missing depth fraction, per N, once).
    force_threshold:
        Contact force above which the force penalty starts, N.
    """

    shelf_x: float = 0.55
    row_half_length: float = 0.25
    board_size: tuple[float, float] = (0.24, 0.02)
    row_book_depth: float = 0.18
    row_book_thickness_range: tuple[float, float] = (0.02, 0.05)
    row_height_range: tuple[float, float] = (0.15, 0.2)
    gap_y_range: tuple[float, float] = (-0.1, 0.1)
    clearance_range: tuple[float, float] = (0.003, 0.02)
    book_size: tuple[float, float, float] = (0.15, 0.03, 0.2)
    book_mass: float = 0.4
    book_friction: float = 0.4
    row_friction: float = 0.4
    grasp_offset: float = 0.0
    start_clearance: tuple[float, float] = (0.05, 0.10)
    start_y_offset: tuple[float, float] = (-0.08, 0.08)
    start_x_offset: tuple[float, float] = (-0.01, 0.01)
    gap_x_noise_std: float = 0.005
    gap_y_noise_std: float = 0.015
    gap_width_noise_std: float = 0.002
    top_noise_std: float = 0.0
    insert_depth: float = 0.08
    success_max_force: float = 40.0
    success_max_tilt: float = 0.3
    peak_force_limit: float | None = None
    limit_penalty: float = 0.0
    max_slide: float | None = None
    slide_weight: float = 0.0
    on_top_band: float = 0.005
    landing_speed_weight: float = 0.0
    landing_speed: float = 0.1
    landing_band: float = 0.03
    forfeit_depth: bool = False
    fail_reward: float | None = None
    dist_weight: float = 10.0
    depth_weight: float = 2.0
    force_weight: float = 0.02
    force_threshold: float = 20.0
    success_bonus: float = 10.0

    def __post_init__(self) -> None:
        check_values(
            self,
            positive=(
                "board_size",
                "row_book_depth",
                "book_mass",
                "book_friction",
                "row_friction",
                "success_max_force",
                "success_max_tilt",
                "peak_force_limit",  # or None
                "on_top_band",
            ),
            at_least_zero=(
                "max_slide",  # or None
                "limit_penalty",
                "slide_weight",
                "landing_speed_weight",
                "landing_speed",
                "landing_band",
                "gap_x_noise_std",
                "gap_y_noise_std",
                "gap_width_noise_std",
                "top_noise_std",
                "dist_weight",
                "depth_weight",
                "force_weight",
                "force_threshold",
                "success_bonus",
            ),
        )
        check_ranges(
            self,
            (
                "row_book_thickness_range",
                "row_height_range",
                "gap_y_range",
                "clearance_range",
                "start_clearance",
                "start_y_offset",
                "start_x_offset",
            ),
        )
        if self.clearance_range[0] <= 0:
            raise ValueError("BookInsertionConfig.clearance_range must be positive")
        if self.row_book_thickness_range[0] <= 0 or min(self.book_size) <= 0:
            raise ValueError("BookInsertionConfig book sizes must be positive")
        if not 0 < self.insert_depth < self.row_height_range[0]:
            raise ValueError("insert_depth must be positive and below the row height")
        if self.insert_depth >= self.book_size[2]:
            raise ValueError("insert_depth must be smaller than the held book's height")


@dataclass
class BookTaskParams:
    """The random part of one BookInsertion episode."""

    gap_y: float
    clearance: float
    row_height: float
    row_books: list[tuple[float, float]]  # (y centre, thickness) of each row book
    start_pos: np.ndarray
    estimate: np.ndarray  # obs["task"]: noisy [gap_x, gap_y, gap_width, top_z]
    rgba: np.ndarray  # (n_books, 4)


class BookInsertionEnv(FrameTaskEnv):
    """Insert a held book into a gap of a row of books (see the module docstring).

    Parameters
    ----------
    task_config:
        :class:`BookInsertionConfig`.
    env_config:
        Defaults to :func:`default_env_config` (10 s episodes); must use ``action_mode="frame"``.
    impedance_config:
        Defaults to the base gains with ``stiffness_rot=task.DEFAULT_STIFFNESS_ROT``.
    max_frame_displacement:
        Action bound per axis and frame, m.
    **kwargs:
        Passed on to :class:`ContactPandaEnv` (``width``, ``height``, ``obs_keys``, ...).
    """

    def __init__(
        self,
        task_config: BookInsertionConfig | None = None,
        env_config: EnvConfig | None = None,
        impedance_config: control.ImpedanceConfig | None = None,
        scene_config: scene.SceneConfig | None = None,
        max_frame_displacement: float = 0.02,
        **kwargs,
    ):
        self.task_cfg = task_config or BookInsertionConfig()
        # Task parameters must exist before the base __init__ builds its first scene.
        self.params = self._default_params()
        self._shelf_body = -1
        self.peak_force = 0.0  # N, the largest frame-end contact force this episode
        self.slide = 0.0  # m, how far the book's bottom slid on the row's top this episode
        self._last_bottom: np.ndarray | None = None  # the bottom's centre at the last frame end
        super().__init__(
            env_config or default_env_config(),
            impedance_config,
            scene_config,
            max_frame_displacement,
            **kwargs,
        )

    # ------------------------------------------------------------------ geometry
    @property
    def row_top(self) -> float:
        """World z of the row books' tops, m."""
        return float(self.task_cfg.board_size[1] + self.params.row_height)

    @property
    def gap_width(self) -> float:
        return float(self.task_cfg.book_size[1] + self.params.clearance)

    def _row_layout(
        self, gap_y: float, gap_width: float, rng: np.random.Generator | None
    ) -> list[tuple[float, float]]:
        cfg = self.task_cfg
        lo, hi = cfg.row_book_thickness_range
        books = []
        for side in (-1.0, 1.0):
            edge = gap_y + side * gap_width / 2.0
            covered = 0.0
            while covered < cfg.row_half_length:
                t = float(rng.uniform(lo, hi)) if rng is not None else 0.5 * (lo + hi)
                books.append((edge + side * (covered + t / 2.0), t))
                covered += t
        books.sort()
        return books

    def _default_params(self) -> BookTaskParams:
        cfg = self.task_cfg
        gap_y = 0.5 * sum(cfg.gap_y_range)
        clearance = 0.5 * sum(cfg.clearance_range)
        row_height = 0.5 * sum(cfg.row_height_range)
        width = cfg.book_size[1] + clearance
        books = self._row_layout(gap_y, width, None)
        top = cfg.board_size[1] + row_height
        start = np.array(
            [cfg.shelf_x, gap_y, top + 0.5 * sum(cfg.start_clearance) + self._book_hang()]
        )
        est = np.array([cfg.shelf_x, gap_y, width, top])
        rgba = np.tile([0.6, 0.4, 0.3, 1.0], (len(books), 1))
        return BookTaskParams(gap_y, clearance, row_height, books, start, est, rgba)

    def _book_hang(self) -> float:
        """Distance from the EE site down to the held book's bottom face, m."""
        return float(self.task_cfg.book_size[2] - self.task_cfg.grasp_offset)

    def _sample_params(self, rng: np.random.Generator) -> BookTaskParams:
        cfg = self.task_cfg
        gap_y = float(rng.uniform(*cfg.gap_y_range))
        clearance = float(rng.uniform(*cfg.clearance_range))
        row_height = float(rng.uniform(*cfg.row_height_range))
        width = cfg.book_size[1] + clearance
        books = self._row_layout(gap_y, width, rng)
        top = cfg.board_size[1] + row_height
        start = np.array(
            [
                cfg.shelf_x + rng.uniform(*cfg.start_x_offset),
                gap_y + rng.uniform(*cfg.start_y_offset),
                top + rng.uniform(*cfg.start_clearance) + self._book_hang(),
            ]
        )
        noise = rng.normal(size=4) * np.array(
            [cfg.gap_x_noise_std, cfg.gap_y_noise_std, cfg.gap_width_noise_std, cfg.top_noise_std]
        )
        est = np.array([cfg.shelf_x, gap_y, width, top]) + noise
        rgba = np.concatenate(
            [rng.uniform(0.15, 0.9, size=(len(books), 3)), np.ones((len(books), 1))], axis=1
        )
        return BookTaskParams(gap_y, clearance, row_height, books, start, est, rgba)

    def _held_book(self) -> scene.ObjectSample:
        cfg = self.task_cfg
        size = np.asarray(cfg.book_size, dtype=float)
        # EE frame: x = world x, y = -world y, z = down. The book's centre hangs below the EE.
        pos = np.array([0.0, 0.0, size[2] / 2.0 - cfg.grasp_offset])
        return scene.ObjectSample(
            "box",
            size,
            cfg.book_mass,
            cfg.book_friction,
            pos,
            np.array([1.0, 0.0, 0.0, 0.0]),
            np.array([0.8, 0.15, 0.1, 1.0]),
        )

    # ------------------------------------------------------------------ hooks
    def _add_episode_fixtures(self, spec: mujoco.MjSpec) -> None:
        cfg, p = self.task_cfg, self.params
        body = spec.worldbody.add_body(name=SHELF_BODY)
        ys = [y for y, _ in p.row_books]
        ts = [t for _, t in p.row_books]
        y_lo, y_hi = ys[0] - ts[0] / 2.0, ys[-1] + ts[-1] / 2.0
        common = {
            "type": mujoco.mjtGeom.mjGEOM_BOX,
            "contype": robot.WORLD_CONTYPE,
            "conaffinity": robot.WORLD_CONAFFINITY,
            "group": robot.GROUP_FIXTURES,
            "friction": [cfg.row_friction, 0.005, 0.0001],
        }
        bx, bz = cfg.board_size
        body.add_geom(
            name="shelf_board",
            size=[bx / 2.0, (y_hi - y_lo) / 2.0 + 0.02, bz / 2.0],
            pos=[cfg.shelf_x, (y_lo + y_hi) / 2.0, bz / 2.0],
            rgba=[0.45, 0.3, 0.2, 1.0],
            **common,
        )
        h = p.row_height
        for i, (y, t) in enumerate(p.row_books):
            body.add_geom(
                name=f"{ROW_BOOK_PREFIX}{i}",
                size=[cfg.row_book_depth / 2.0, t / 2.0, h / 2.0],
                pos=[cfg.shelf_x, y, bz + h / 2.0],
                rgba=p.rgba[i],
                **common,
            )

    def _fixture_bodies(self) -> set[int]:
        self._shelf_body = int(self.model.body(SHELF_BODY).id)
        return {self._shelf_body}

    def _task_observation_space(self) -> dict[str, spaces.Space]:
        return {"task": spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float32)}

    def _task_observation(self) -> dict[str, np.ndarray]:
        return {"task": self.params.estimate.astype(np.float32)}

    def _episode_reset(self, rng: np.random.Generator) -> None:
        for _ in range(max(1, self.cfg.settle_retries)):
            self.params = self._sample_params(rng)
            self._build(scene.SceneSample(objects=[], held=self._held_book()))
            if self._place_robot(self.params.start_pos) and self._settle():
                return
        raise RuntimeError("could not settle the BookInsertion scene")

    # ------------------------------------------------------------------ task state
    def book_bottom(self) -> tuple[np.ndarray, float]:
        """World position of the centre of the held book's bottom face, and its tilt (rad)."""
        g = self.info_ids.held_geom
        axis = self.data.geom_xmat[g].reshape(3, 3)[:, 2]  # book z: down when upright
        bottom = self.data.geom_xpos[g] + axis * self.task_cfg.book_size[2] / 2.0
        tilt = float(np.arccos(np.clip(-axis[2], -1.0, 1.0)))
        return bottom, tilt

    def goal_point(self) -> np.ndarray:
        """Target of the book bottom: gap centre, ``insert_depth`` below the row top."""
        return np.array(
            [self.task_cfg.shelf_x, self.params.gap_y, self.row_top - self.task_cfg.insert_depth]
        )

    def insertion_depth(self, bottom: np.ndarray) -> float:
        cfg = self.task_cfg
        inside = (
            abs(bottom[1] - self.params.gap_y) <= self.gap_width / 2.0
            and abs(bottom[0] - cfg.shelf_x) <= cfg.row_book_depth / 2.0
        )
        return float(max(0.0, self.row_top - bottom[2])) if inside else 0.0

    def resting_on_row(self, contacts, bottom: np.ndarray) -> bool:
        """Whether the held book rests on the row's top: it touches a row book at most
        ``on_top_band`` below the top and its bottom's centre is not lower than that."""
        low = self.row_top - self.task_cfg.on_top_band
        if bottom[2] < low or not len(contacts):
            return False
        on_row = np.char.startswith(contacts.partner.astype(str), ROW_BOOK_PREFIX)
        return bool(np.any(on_row & (contacts.pos_world[:, 2] >= low)))

    PRIVILEGED_FIELDS = (
        "goal_dx",  # the goal point minus the book bottom's centre, world frame, m
        "goal_dy",
        "goal_dz",
        "gap_width",  # m
        "book_tilt",  # rad
        "slide",  # m slid on the row's top so far
        "peak_force",  # N, the largest total contact force so far
    )

    def privileged_state(self) -> np.ndarray:
        """Where the gap is from the book, how wide, and the episode's slide and peak force
        (``PRIVILEGED_FIELDS``; units there)."""
        bottom, tilt = self.book_bottom()
        return np.array(
            [*(self.goal_point() - bottom), self.gap_width, tilt, self.slide, self.peak_force]
        )

    def _task_reward(self, info: dict) -> tuple[float, bool]:
        cfg = self.task_cfg
        bottom, tilt = self.book_bottom()
        depth = self.insertion_depth(bottom)
        contacts = info["contacts"]
        force = contacts.total_normal_force
        self.peak_force = max(self.peak_force, force)
        slid = 0.0
        if self._last_bottom is not None and self.resting_on_row(contacts, bottom):
            slid = float(np.linalg.norm(bottom[:2] - self._last_bottom[:2]))
        landing_excess = 0.0
        height = bottom[2] - self.row_top
        if (
            self._last_bottom is not None
            and -cfg.on_top_band <= height <= cfg.landing_band
            and depth == 0.0
        ):
            speed = max(0.0, self._last_bottom[2] - bottom[2]) * self.cfg.frame_hz
            landing_excess = max(0.0, speed - cfg.landing_speed)
        self._last_bottom = bottom.copy()
        self.slide += slid
        failed = bool(
            (cfg.peak_force_limit is not None and self.peak_force > cfg.peak_force_limit)
            or (cfg.max_slide is not None and self.slide > cfg.max_slide)
        )
        success = bool(
            depth >= cfg.insert_depth
            and force <= cfg.success_max_force
            and tilt <= cfg.success_max_tilt
            and not failed
        )
        dist = float(np.linalg.norm(bottom - self.goal_point()))
        over_limit = cfg.peak_force_limit is not None and force > cfg.peak_force_limit
        credited = 0.0 if failed and cfg.forfeit_depth else min(depth / cfg.insert_depth, 1.0)
        reward = (
            -cfg.dist_weight * dist
            - cfg.depth_weight * (1.0 - credited)
            - cfg.force_weight * max(0.0, force - cfg.force_threshold)
            - cfg.limit_penalty * float(over_limit)
            - cfg.slide_weight * slid
            - cfg.landing_speed_weight * landing_excess
            + cfg.success_bonus * float(success)
        )
        if failed and cfg.fail_reward is not None:
            reward = cfg.fail_reward
        info.update(
            is_success=success,
            failed=failed,
            insertion_depth=depth,
            gap_y=float(self.params.gap_y),
            gap_width=self.gap_width,
            clearance=float(self.params.clearance),
            row_top=self.row_top,
            book_bottom=bottom,
            book_tilt=tilt,
            contact_force=force,
            peak_force=self.peak_force,
            slide=self.slide,
        )
        return float(reward), success

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self.peak_force, self.slide, self._last_bottom = 0.0, 0.0, None
        obs, info = super().reset(seed=seed, options=options)
        self._task_reward(info)  # the task keys of info on reset too
        return obs, info


# ---------------------------------------------------------------------- BookInsertionGentle-v0
def gentle_env_config() -> EnvConfig:
    """Timing of BookInsertionGentle-v0: as v0's (:func:`default_env_config`) with 6 s episodes."""
    return dataclasses.replace(default_env_config(), episode_seconds=6.0)


def gentle_task_config(**overrides) -> BookInsertionConfig:
    """Task parameters of BookInsertionGentle-v0: insert *gently*, with less time and a worse
    estimate than v0.

    v0 checks the contact force (at most ``success_max_force``, 40 N) only at the success
    frame. PPO without contact observations then learns (measured on v0 with 3 s episodes,
    this noise and the start over the estimate) to set the book on the row beside the
    estimate and slide it across, pressed down hard (a median peak of 57 N), until it drops
    into the gap: a search that needs no contact location and would damage real books. It
    applies the same 40 N to every frame of the episode (``peak_force_limit``; the scripted
    contact-guided policy stays below 24 N) and charges each frame above it
    ``limit_penalty`` = ``success_bonus``: without that charge a PPO agent with ground-truth
    contacts (160,000 steps, seed 0, mean action) had found the gap and inserted the book,
    but crossed 40 N on the way, unseen, in 14 of its 18 failures over 60 held-out episodes. It charges force above 20 N five times as much
    (``force_weight``), widens the estimate's noise to 2 cm and gives 6 s
    (:func:`gentle_env_config`). ``overrides``: other field values.
    """
    values = {
        "gap_y_noise_std": 0.02,
        "peak_force_limit": 40.0,
        "limit_penalty": 10.0,
        "force_weight": 0.1,
    }
    values.update(overrides)
    return BookInsertionConfig(**values)


def make_gentle(
    task_config: BookInsertionConfig | None = None,
    env_config: EnvConfig | None = None,
    **kwargs,
) -> BookInsertionEnv:
    """``BookInsertionGentle-v0``: :class:`BookInsertionEnv` with :func:`gentle_task_config` and
    :func:`gentle_env_config` unless other configs are given; ``kwargs`` as for the env."""
    return BookInsertionEnv(
        task_config=task_config or gentle_task_config(),
        env_config=env_config or gentle_env_config(),
        **kwargs,
    )


# ---------------------------------------------------------------------- BookInsertionNoSlide-v0
def no_slide_task_config(**overrides) -> BookInsertionConfig:
    """Task parameters of BookInsertionNoSlide-v0: :func:`gentle_task_config`, and the book
    may slide at most 2 cm on the row's top in an episode (``max_slide``), each metre there
    costing 250 (``slide_weight``: the whole 2 cm half the success bonus).

    On the gentle variant a sweep along the row's top finds the gap without knowing where
    the book touches; here it fails. The scripted policy over seeds 0-99: reading the gap
    from a touch it succeeds in 98 (the book slid at most 0.2 cm on the row when it succeeded;
    90 before it lifted the book before moving it and probed beside a solid touch), sweeping
    in 44 (85 on the gentle variant; it slid up to 13.5 cm), blind in 44. A PPO agent with ground-truth contacts and
    without frame history (160,000 steps, seed 0) slid more than 2 cm in 24 of 40 held-out
    episodes, 22 of them after it had found the gap (18 slid 2.3-4.8 cm): once the book is
    lifted, the contact that showed the gap is gone from its observation. Twice the charge
    (500 per metre, the whole 2 cm worth the success bonus) stalled that agent at a rollout
    success rate of 0 for 63,000 steps while ``none`` rose to 0.3 by 100,000 (stopped);
    at 250 per metre one of two seeds stalled the same way. Without the charge (0 per metre)
    ground truth led ``none`` by 10.5 points over two seeds (37% vs 26.5%, README), at 250
    it trailed; 250 stays as the first measured setting. ``overrides``: other field values.
    """
    values = {"max_slide": 0.02, "slide_weight": 250.0}
    values.update(overrides)
    return gentle_task_config(**values)


def make_no_slide(
    task_config: BookInsertionConfig | None = None,
    env_config: EnvConfig | None = None,
    **kwargs,
) -> BookInsertionEnv:
    """``BookInsertionNoSlide-v0``: :class:`BookInsertionEnv` with :func:`no_slide_task_config`
    and :func:`gentle_env_config` (6 s) unless other configs are given; ``kwargs`` as for the
    env."""
    return make_gentle(task_config or no_slide_task_config(), env_config, **kwargs)
