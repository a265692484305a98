"""A reactive book-insertion controller: a teacher that a feed-forward policy can imitate.

:class:`~policies.scripted.BookInsertionPolicy` is a state machine: its phase, the probes
it made and the row spans it felt solid are its own memory, which an agent imitating it
does not see, so its clones act on observations that do not determine the teacher's
action (DAgger then fails, docs/rl_results.md). :class:`ReactiveBookPolicy` keeps no memory
but what :class:`~contact_gym.wrappers.ContactMemory` with ``pool_touch=True`` gives an
agent: the contact points of the latest touch, pooled over its frames. Its action is a
function of the current frame (EE pose, commanded target, the noisy task estimate, the
contacts) and that memory.

Measured on ``BookInsertionNoSlide-v0`` (``python -m policies.scripted --task
book-no-slide --policy reactive --seeds 100 --first-seed 1000000``, and ``1001000``): 92 and
93 of 100 with the simulator's contacts (``BookInsertionPolicy``: 94 and 95), 31 of the
first 100 without contacts (``--contact none``: it never reads a touch).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contact_gym.config_checks import check_values
from contact_gym.envs.contact_panda import PROPRIO_SLICES
from policies.scripted import BookPolicyBase


@dataclass
class ReactivePolicyConfig:
    """Gains and thresholds of :class:`ReactiveBookPolicy` (metres, metres per frame).

    Attributes
    ----------
    hover:
        Height of the book bottom above the row top while aligning over the estimate, m.
    approach_speed, descend_speed, slow_speed:
        Target speeds of aligning (xy), descending, and descending the last ``near`` above
        the row (a slower landing: 12 mm/frame onto an edge peaked past the 40 N limit), m/frame.
    near:
        Height of the book bottom above the row below which it descends at ``slow_speed``, m.
    contact_band:
        Contacts within this height of the row top count as on top of the row, m.
    drop_margin:
        The book counts as in the gap when its bottom is this far below the row top, m.
    full_fraction:
        A touch whose contacts span more than this fraction of the book's thickness is
        supported under both ends (on a neighbour's top): no edge, probe elsewhere.
    edge_margin:
        The book is set down with its side this far past the felt edge, into the gap, m.
    lift:
        Height of the book bottom above the row top while moving to an aim, m.
    clear:
        The book may move sideways only once its bottom is this far above the row top and
        it touches nothing (moving along y while touching drags it on the row), m.
    lift_speed:
        Per-frame bound of the lift's correction of the EE height, m.
    aim_tol:
        How close the EE and its target must be to the aim before the book is set down, m.
    probe_step:
        Probes after a touch on a neighbour's top go to the estimate +1, -1, +2, -2 ... steps
        (from where the last touch was: the sequence needs no counter), m.
    probe_tol:
        A touch within this of the estimate counts as the first probe's origin, m.
    land_depth:
        A touch with the book's bottom less than this below the row top is a landing on
        the row (not the gap's sides scraping a book on its way in), m.
    """

    hover: float = 0.02
    approach_speed: float = 0.02
    descend_speed: float = 0.012
    slow_speed: float = 0.006
    near: float = 0.006
    contact_band: float = 0.015
    drop_margin: float = 0.008
    full_fraction: float = 0.75
    edge_margin: float = 0.0015
    lift: float = 0.006
    clear: float = 0.003
    lift_speed: float = 0.006
    aim_tol: float = 0.0015
    probe_step: float = 0.03
    probe_tol: float = 0.008
    land_depth: float = 0.004

    def __post_init__(self) -> None:
        check_values(self)  # every number finite


class ReactiveBookPolicy(BookPolicyBase):
    """Book insertion from the current frame and the latest touch.

    * no touch yet: align above the estimated gap (``obs["task"]``), ``hover`` above the row,
      then descend;
    * a touch on the row's top (pooled over its frames): its contacts span ``[lo, hi]`` in
      y. Supported from one end of its bottom to an edge, the book's centre lies off the
      span's middle toward the gap, so the gap is beyond ``lo`` when the bottom's centre is
      below the middle and beyond ``hi`` otherwise; the aim puts the book's side
      ``edge_margin`` past that edge. A span of nearly the book's thickness is a
      neighbour's top: the aim is the next probe about the estimate. The book is lifted,
      moved to the aim and set down; landing on the row again makes a new touch;
    * in the gap: comply laterally and push down to the insertion depth.

    Parameters are :class:`~policies.scripted.BookPolicyBase`'s; ``config`` is a
    :class:`ReactivePolicyConfig`.
    """

    config_class = ReactivePolicyConfig

    def reset(self) -> None:
        self.target: np.ndarray | None = None  # the commanded EE target, integrated
        self.touch = np.zeros((0, 3))  # row-top contacts of the latest touch, pooled
        self._touching = False

    def remember(self, on_top: np.ndarray) -> None:
        """Pool this frame's row-top contacts into the latest touch (a new touch starts
        after a frame without any), as ``ContactMemory(pool_touch=True)`` does."""
        if len(on_top):
            self.touch = np.vstack([self.touch, on_top]) if self._touching else on_top
        self._touching = bool(len(on_top))

    def aim_from(self, touch: np.ndarray, bottom_y: float, gap_y: float) -> float:
        """World y of the EE at which to set the book down next, from a touch's contacts
        (``touch``, (N, 3) world points on the row's top), the y of the centre of the
        book's bottom now and the estimated gap centre ``gap_y``."""
        cfg = self.cfg
        lo, hi = float(touch[:, 1].min()), float(touch[:, 1].max())
        if hi - lo > cfg.full_fraction * self.book_size[1]:
            # On a neighbour's top. From the estimate +1, -1, +2, -2 ... steps: each probe's
            # touch says where the next goes.
            offset = 0.5 * (lo + hi) - gap_y
            return gap_y - offset + (0.0 if offset > cfg.probe_tol else cfg.probe_step)
        reach = self.book_size[1] / 2.0 + cfg.edge_margin
        return lo - reach if bottom_y < 0.5 * (lo + hi) else hi + reach

    def act(self, obs: dict, contacts: np.ndarray) -> np.ndarray:
        """Action for this frame from the observation and the (N, 3) contact points."""
        cfg = self.cfg
        ee = np.asarray(obs["proprio"][PROPRIO_SLICES["ee_pos"]], float)
        quat = np.asarray(obs["proprio"][PROPRIO_SLICES["ee_quat"]], float)
        gap_x, gap_y, _gap_w, top = (float(v) for v in obs["task"])
        if self.target is None:
            self.target = ee.copy()
        contacts = np.asarray(contacts, float).reshape(-1, 3)
        on_top = contacts[np.abs(contacts[:, 2] - top) < cfg.contact_band]
        touching = len(on_top) > 0
        self.remember(on_top)
        bottom_z = ee[2] - self.hang
        down = top - self.insert_depth + self.hang  # the EE height of the full insertion
        if bottom_z < top - cfg.drop_margin:
            # In the gap: comply laterally (the target follows the EE), push down.
            comply = ee[:2] + 0.5 * (self.target[:2] - ee[:2])
            return self._move_to(np.array([*comply, down - 0.01]), np.array([0.005, 0.005, 0.02]))
        if len(self.touch) == 0:
            goal = np.array([gap_x, gap_y, top + cfg.hover + self.hang])
            if np.linalg.norm(ee[:2] - goal[:2]) < 0.003 and ee[2] < goal[2] + 0.005:
                return self._descend(np.array([gap_x, gap_y, down]), bottom_z - top)
            speed = np.array([cfg.approach_speed, cfg.approach_speed, cfg.descend_speed])
            return self._move_to(goal, speed)
        bottom_y = float(self.bottom_centre(ee, quat)[1])
        aim = self.aim_from(self.touch, bottom_y, gap_y)
        at_aim = abs(ee[1] - aim) < cfg.aim_tol and abs(self.target[1] - aim) < cfg.aim_tol
        landed = touching and bottom_z > top - cfg.land_depth
        if at_aim and not (landed and abs(bottom_y - aim) > cfg.aim_tol):
            return self._descend(np.array([gap_x, aim, down]), bottom_z - top)
        # Lift (the target first back up to the EE: it was pressed below it), then move.
        lifted = bottom_z > top + cfg.clear and not touching
        dz = max(ee[2] - self.target[2], 0.0) + np.clip(
            top + cfg.lift + self.hang - ee[2], -cfg.lift_speed, cfg.lift_speed
        )
        lateral = cfg.approach_speed if lifted else 0.0
        delta = np.array(
            [
                np.clip(gap_x - self.target[0], -0.002, 0.002),
                np.clip(aim - self.target[1], -lateral, lateral),
                dz,
            ]
        )
        delta = np.clip(delta, -self.max_step, self.max_step)
        self.target = self.target + delta
        return delta.astype(np.float32)

    def _descend(self, goal: np.ndarray, height: float) -> np.ndarray:
        speed = self.cfg.slow_speed if height < self.cfg.near else self.cfg.descend_speed
        return self._move_to(goal, np.array([0.002, 0.002, speed]))
