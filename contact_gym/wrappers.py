"""Observation wrappers that expose contact estimates to agents.

:class:`Im2ContactObservation` adds, to a ContactPanda (or task) env's Dict observation:

* ``obs["contact_heatmap"]``: a contact probability map, either the crop around the EE
  pixel (the im2contact window, downsampled) or the whole frame downsampled; float32 in
  [0, 1].
* ``obs["contact_points"]``: the top-K contact points, (K, 6) float32 rows of
  ``(u / W, v / H, score, x, y, z)``: the normalized pixel, the score, and the 3D point in
  the world frame (m), back-projected through the depth image. Unused rows are zero.

``source="model"`` runs the im2contact model (:class:`perception.predictor.Im2Contact`,
the shipped weights by default); ``source="ground_truth"`` uses the env's own contacts
(``info["contact_heatmap"]`` and ``info["contacts"]``), so both are interchangeable.
``info["contact_metrics"]`` reports online precision/recall of the points against the
ground truth (the paper's matching: Hungarian, matches under 15 px).

:class:`ContactMemory` (on top of it) keeps the contact points of the latest frame that had
any, so that a policy without memory still knows where the held object last touched after
it has been lifted off. :class:`ContactOffsets` expresses the points in the EE frame, where
a point on the held object keeps its coordinates however the arm moves.
:class:`FrameStackKeys` stacks the last frames of chosen keys only (the vectors, not the
heatmap). :class:`MaskProprio` zeroes parts of the proprioception (the joint velocities).
:class:`PrivilegedState` adds the simulator's task state, for an asymmetric critic.
:class:`BlindContacts` shows an agent no contact at every frame (a test-time ablation).
"""

from __future__ import annotations

from collections import deque
from typing import Any

import cv2
import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from contact_gym.contacts import heatmap as contact_heatmap
from contact_gym.contacts import pixel_map
from contact_gym.envs.contact_panda import PROPRIO_SLICES
from perception.crop import window_top_left
from perception.metrics import MetricsConfig, match

SOURCES = ("ground_truth", "model")
HEATMAP_MODES = ("crop", "full")
MODEL_MAPS = ("probability", "peaks")
CROP_SIZE = (90, 110)  # rows x cols, the paper's window


class Im2ContactObservation(gym.ObservationWrapper):
    """Add a contact heatmap and top-K contact points to the observation.

    Parameters
    ----------
    env:
        A ContactPanda-family env (Dict observations, ground truth in ``info``).
    source:
        ``"ground_truth"`` or ``"model"``.
    predictor:
        An ``Im2Contact`` instance for ``source="model"``; None loads the shipped weights.
    heatmap:
        ``"crop"`` (a window centred on the EE pixel) or ``"full"`` (the whole frame).
    crop_size:
        (rows, cols) of the crop window, px of the camera image; default the paper's 90x110.
        The window is in pixels, so at twice the image size it covers a quarter of the scene
        (scale it with the image to keep the area).
    heatmap_size:
        (rows, cols) the heatmap is resized to, px.
    top_k:
        Number of contact points in ``obs["contact_points"]``.
    drop_keys:
        Keys of the wrapped observation to remove (e.g. ``("depth",)`` so that an agent
        only sees the contact summary and proprioception).
    match_threshold_px:
        Distance under which a point matches a ground-truth contact, for the online metrics.
    model_map:
        What ``source="model"`` puts in the heatmap and the point scores. ``"probability"``:
        the network's map and peak scores as they are; a calibrated network's peaks are small
        (measured on scripted ToolPoke frames: median heatmap maximum 0.016 in contact frames,
        0.003 without contact, against 0.89 for ground truth). ``"peaks"``: the map rebuilt
        from the model's NMS peaks the way ground truth's is (unit Gaussian blobs of the
        env's ``heatmap_sigma``, scores 1), so that model and ground-truth observations
        have the same scale and an agent can switch between them.
    """

    def __init__(
        self,
        env: gym.Env,
        source: str = "ground_truth",
        predictor: Any | None = None,
        heatmap: str = "crop",
        heatmap_size: tuple[int, int] = (45, 55),
        crop_size: tuple[int, int] = CROP_SIZE,
        top_k: int = 5,
        drop_keys: tuple[str, ...] = (),
        match_threshold_px: float = 15.0,
        model_map: str = "probability",
    ):
        super().__init__(env)
        if source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
        if model_map not in MODEL_MAPS:
            raise ValueError(f"model_map must be one of {MODEL_MAPS}, got {model_map!r}")
        self.model_map = model_map
        if heatmap not in HEATMAP_MODES:
            raise ValueError(f"heatmap must be one of {HEATMAP_MODES}, got {heatmap!r}")
        if top_k < 1:
            raise ValueError("top_k must be >= 1")
        if not isinstance(env.observation_space, spaces.Dict):
            raise TypeError("Im2ContactObservation needs a Dict observation space")
        if len(heatmap_size) != 2 or min(heatmap_size) < 1:
            raise ValueError(f"heatmap_size must be (rows, cols), each >= 1, got {heatmap_size}")
        unknown = sorted(set(drop_keys) - set(env.observation_space.spaces))
        if unknown:
            raise ValueError(
                f"drop_keys {unknown} are not in the observation; its keys: "
                f"{sorted(env.observation_space.spaces)}"
            )
        self.source, self.heatmap_mode, self.top_k = source, heatmap, int(top_k)
        self.heatmap_size = tuple(int(s) for s in heatmap_size)
        self.drop_keys = tuple(drop_keys)
        self.match_threshold_px = float(match_threshold_px)
        if source == "model" and predictor is None:
            from perception.predictor import Im2Contact

            predictor = Im2Contact.from_pretrained()
        self.predictor = predictor

        base = env.unwrapped
        self.image_hw = (base.camera_cfg.height, base.camera_cfg.width)
        self.crop_size = tuple(int(c) for c in crop_size)
        if len(self.crop_size) != 2 or not all(
            0 < c <= n for c, n in zip(self.crop_size, self.image_hw, strict=True)
        ):
            raise ValueError(
                f"crop_size must be (rows, cols) within the {self.image_hw[0]}x"
                f"{self.image_hw[1]} image, got {crop_size}"
            )
        entries = {k: v for k, v in env.observation_space.spaces.items() if k not in drop_keys}
        entries["contact_heatmap"] = spaces.Box(0.0, 1.0, self.heatmap_size, np.float32)
        entries["contact_points"] = spaces.Box(-1e3, 1e3, (self.top_k, 6), np.float32)
        self.observation_space = spaces.Dict(entries)
        self._info: dict = {}
        self.last_probability: np.ndarray | None = None
        self._prev_depth: np.ndarray | None = None
        self._obj_ref: np.ndarray | None = None
        self._obj_ref_uv: np.ndarray | None = None
        self._totals = np.zeros(3, dtype=np.int64)  # tp, fp, fn over the episode

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        base = self.env.unwrapped
        self._prev_depth = None
        self._totals[:] = 0
        if self.source == "model":
            self._obj_ref = base.render_object_reference()
            self._obj_ref_uv = np.asarray(info["ee_pixel"], dtype=np.float32)
        self._info = info
        out = self.observation(obs)
        info.update(self._metrics_info())
        return out, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._info = info
        out = self.observation(obs)
        info.update(self._metrics_info())
        return out, reward, terminated, truncated, info

    def observation(self, observation: dict) -> dict:
        info = self._info
        base = self.env.unwrapped
        depth = base._last_depth
        ee_uv = np.asarray(info["ee_pixel"], dtype=np.float64)
        if self.source == "ground_truth":
            prob = info["contact_heatmap"]
            contacts = info["contacts"]
            mask = contacts.in_image
            uv = contacts.pixel[mask]
            scores = np.ones(len(uv))
            points = contacts.pos_world[mask]
        else:
            prob, uv, scores, points = self._predict(depth, ee_uv, info)
            if self.model_map == "peaks":
                prob = self._peak_map(uv, prob.shape)
                scores = np.where(np.asarray(scores) > 0, 1.0, 0.0)
        self._last_points_uv = uv
        self.last_probability = prob  # full-frame map, for visualisation
        out = {k: v for k, v in observation.items() if k not in self.drop_keys}
        out["contact_heatmap"] = self._heatmap(prob, ee_uv)
        out["contact_points"] = self._points(uv, scores, points)
        self._prev_depth = depth
        self._update_metrics(info)
        return out

    # ------------------------------------------------------------------ pieces
    def _predict(self, depth: np.ndarray, ee_uv: np.ndarray, info: dict):
        prev = self._prev_depth if self._prev_depth is not None else depth
        kwargs = {"prev_depth": prev, "obj_ref": self._obj_ref, "obj_ref_ee_uv": self._obj_ref_uv}
        prob = self.predictor.predict(depth, ee_uv, **kwargs)
        # Imported here: the ground-truth source should not need torch.
        from perception.predictor import contacts_from_prob

        found = contacts_from_prob(
            prob,
            depth,
            info["K"],
            info["T_cam_world"],
            MetricsConfig(max_peaks=max(self.top_k, 15)),
        )
        points = np.nan_to_num(found.points_world, nan=0.0)  # no depth return: zeros
        return prob, found.uv, found.scores, points

    def _peak_map(self, uv: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
        """Ground truth's heatmap construction applied to the model's peak pixels."""
        binary = pixel_map(uv, shape[0], shape[1])
        return contact_heatmap(binary, float(self.env.unwrapped.cfg.heatmap_sigma))

    def _heatmap(self, prob: np.ndarray, ee_uv: np.ndarray) -> np.ndarray:
        if self.heatmap_mode == "crop":
            # sizes checked in __init__; Python floats: numpy's scalar maths costs ~100 us a frame
            top, left = window_top_left(
                float(ee_uv[0]), float(ee_uv[1]), self.image_hw, self.crop_size
            )
            prob = prob[top : top + self.crop_size[0], left : left + self.crop_size[1]]
        rows, cols = self.heatmap_size
        # INTER_AREA keeps the mass of sharp peaks when shrinking.
        resized = cv2.resize(prob.astype(np.float32), (cols, rows), interpolation=cv2.INTER_AREA)
        return np.clip(resized, 0.0, 1.0).astype(np.float32)

    def _points(self, uv: np.ndarray, scores: np.ndarray, points: np.ndarray) -> np.ndarray:
        out = np.zeros((self.top_k, 6), dtype=np.float32)
        if len(uv):
            order = np.argsort(-scores, kind="stable")[: self.top_k]
            h, w = self.image_hw
            out[: len(order), 0] = uv[order, 0] / w
            out[: len(order), 1] = uv[order, 1] / h
            out[: len(order), 2] = scores[order]
            out[: len(order), 3:] = points[order]
        return out

    def _update_metrics(self, info: dict) -> None:
        contacts = info["contacts"]
        gt = contacts.pixel[contacts.in_image]
        pred = self._last_points_uv
        result = match(gt, pred, self.match_threshold_px)
        self._frame_counts = np.array([result.tp, result.fp, result.fn])
        self._totals += self._frame_counts

    def _metrics_info(self) -> dict:
        tp, fp, fn = (int(x) for x in self._totals)
        return {
            "contact_metrics": {
                "tp": tp,
                "fp": fp,
                "fn": fn,
                "precision": tp / (tp + fp) if tp + fp else 1.0,
                "recall": tp / (tp + fn) if tp + fn else 1.0,
            }
        }


def _contact_points_space(env: gym.Env, wrapper: str) -> spaces.Dict:
    """``env``'s Dict observation space; ``TypeError`` naming ``wrapper`` if it has no
    ``contact_points``."""
    space = env.observation_space
    if not isinstance(space, spaces.Dict) or "contact_points" not in space.spaces:
        raise TypeError(
            f"{wrapper} needs a Dict observation with 'contact_points' (wrap the env in "
            "Im2ContactObservation first)"
        )
    return space


class ContactOffsets(gym.ObservationWrapper):
    """Add the contact points in the EE frame: where on the held object it touches.

    ``obs["contact_points"]`` gives the points in the world frame: to tell which end of a
    held book rests on a shelf, a policy must subtract the EE position and undo its
    rotation, at millimetre precision, from inputs normalized over the whole workspace.
    This wrapper does that arithmetic once and adds

    * ``obs["contact_offsets"]``: (K, 4) float32 rows of ``(score, x, y, z)``, the score of
      the row of ``obs["contact_points"]`` and its point in the EE frame,
      ``R_ee^T (p - p_ee)`` (m); rows of score 0 (no point) are zeros, and a scored row
      without a 3D point (the model's peak on a pixel with no depth return, whose point
      ``contact_points`` leaves at zero) keeps its score with a zero offset.

    The EE pose is the env's (:meth:`ContactPandaEnv.ee_pose`) at the same frame as the
    points. Put it right after :class:`Im2ContactObservation`, before
    :class:`ContactMemory` (which then remembers the offsets too).
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        space = _contact_points_space(env, "ContactOffsets")
        k = space["contact_points"].shape[0]
        entries = dict(space.spaces)
        entries["contact_offsets"] = spaces.Box(-1e3, 1e3, (k, 4), np.float32)
        self.observation_space = spaces.Dict(entries)

    def observation(self, observation: dict) -> dict:
        points = np.asarray(observation["contact_points"], dtype=np.float64)
        pos, quat = self.env.unwrapped.ee_pose()
        rot = np.empty(9)
        mujoco.mju_quat2Mat(rot, quat)
        offsets = np.zeros((len(points), 4), dtype=np.float32)
        used = points[:, 2] > 0
        offsets[used, 0] = points[used, 2]
        located = used & points[:, 3:].any(axis=1)
        # Row vectors: (p - p_ee) R is R^T (p - p_ee) for each row.
        offsets[located, 1:] = (points[located, 3:] - pos) @ rot.reshape(3, 3)
        out = dict(observation)
        out["contact_offsets"] = offsets
        return out


class ContactMemory(gym.ObservationWrapper):
    """Remember the contact points of the latest frame that had any.

    A feed-forward policy sees only the current frame: once the held object is lifted off
    what it touched, the contact that showed where it was is gone from its observation.
    This wrapper adds

    * ``obs["contact_memory"]``: ``obs["contact_points"]`` (the same (K, 6) rows: normalized
      pixel, score, 3D point in the world frame, m) of the latest frame in the episode with
      at least one point of positive score; zeros before the first contact;
    * ``obs["contact_memory_age"]``: (1,) seconds since that frame (0 while in contact),
      capped at ``max_age``; ``max_age`` before the first contact;
    * ``obs["contact_offsets_memory"]``, when the observation has ``contact_offsets``
      (:class:`ContactOffsets`): that frame's offsets, in the EE frame of that frame.

    Parameters
    ----------
    env:
        An env whose Dict observation has ``contact_points``, e.g. an
        :class:`Im2ContactObservation`.
    max_age:
        Cap of ``contact_memory_age``, s; default 2 s (20 frames at 10 Hz), beyond which an
        older touch is not told apart.
    pool_touch:
        Remember the latest *touch* (the run of consecutive frames with contact) rather
        than its last frame: the scored rows of all its frames, pooled, and when there
        are more than K of them the K spread farthest apart in the world frame
        (farthest-point sampling from the row of smallest y, so the touch's extremes are
        kept). A held object resting on an edge rocks, and a single frame reports
        contacts at one end of the supported span or the other; the pooled touch has
        both. Offsets (``contact_offsets_memory``) are kept for the same rows.
    """

    def __init__(self, env: gym.Env, max_age: float = 2.0, pool_touch: bool = False):
        super().__init__(env)
        self.pool_touch = bool(pool_touch)
        self._pooled: dict[str, np.ndarray] | None = None  # the current touch's rows
        space = _contact_points_space(env, "ContactMemory")
        if not max_age > 0:
            raise ValueError(f"max_age must be positive (s), got {max_age}")
        self.max_age = float(max_age)
        self.frame_dt = 1.0 / float(env.unwrapped.cfg.frame_hz)
        # Observation key -> the key of its memory.
        self._remembered = {"contact_points": "contact_memory"}
        if "contact_offsets" in space.spaces:
            self._remembered["contact_offsets"] = "contact_offsets_memory"
        entries = dict(space.spaces)
        for key, memory_key in self._remembered.items():
            box = space[key]
            entries[memory_key] = spaces.Box(box.low, box.high, box.shape, np.float32)
        entries["contact_memory_age"] = spaces.Box(0.0, self.max_age, (1,), np.float32)
        self.observation_space = spaces.Dict(entries)
        self._memory = {key: np.zeros(space[key].shape, np.float32) for key in self._remembered}
        self._age = self.max_age

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._memory = {key: np.zeros_like(value) for key, value in self._memory.items()}
        self._age = self.max_age
        self._pooled = None
        return super().reset(seed=seed, options=options)

    def observation(self, observation: dict) -> dict:
        scored = np.asarray(observation["contact_points"])[:, 2] > 0
        if scored.any():
            if self.pool_touch:
                self._memory = self._pool(observation, scored)
            else:
                self._memory = {
                    key: np.asarray(observation[key], np.float32).copy() for key in self._remembered
                }
            self._age = 0.0
        else:
            self._pooled = None  # the touch is over
            # Before the first contact the age stays at the cap: nothing was seen.
            self._age = min(self._age + self.frame_dt, self.max_age)
        out = dict(observation)
        for key, memory_key in self._remembered.items():
            out[memory_key] = self._memory[key].copy()
        out["contact_memory_age"] = np.array([self._age], dtype=np.float32)
        return out

    def _pool(self, observation: dict, scored: np.ndarray) -> dict[str, np.ndarray]:
        """Add this frame's scored rows to the current touch; its K most spread rows."""
        rows = {key: np.asarray(observation[key], np.float32)[scored] for key in self._remembered}
        if self._pooled is None:
            self._pooled = rows
        else:
            self._pooled = {key: np.vstack([self._pooled[key], rows[key]]) for key in rows}
        points = self._pooled["contact_points"]
        chosen = farthest_points(
            points[:, 3:6].astype(np.float64), len(self._memory["contact_points"])
        )
        memory = {}
        for key, pooled in self._pooled.items():
            out = np.zeros_like(self._memory[key])
            out[: len(chosen)] = pooled[chosen]
            memory[key] = out
        return memory


def farthest_points(points: np.ndarray, k: int) -> np.ndarray:
    """Indices of up to ``k`` of the (N, 3) ``points`` spread farthest apart: greedy
    farthest-point sampling from the point of smallest y (ties: the first), in order."""
    n = len(points)
    if n <= k:
        return np.arange(n)
    chosen = [int(np.argmin(points[:, 1]))]
    dist = np.linalg.norm(points - points[chosen[0]], axis=1)
    while len(chosen) < k:
        nxt = int(np.argmax(dist))
        if dist[nxt] <= 0.0:
            break  # the rest repeat chosen points
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(points - points[nxt], axis=1))
    return np.array(chosen)


class FrameStackKeys(gym.Wrapper):
    """The last ``stack_size`` frames of chosen keys of a Dict observation, oldest first;
    every other key as in the current frame.

    gymnasium's ``FrameStackObservation`` stacks every key. With a contact heatmap among
    them the heatmap's frames are nearly all of an observation's bytes (96% of 8 frames of
    the book tasks' 45x55 heatmap and vectors: 79 of 82 kB), while the proprioception and contact
    points carry the history a memoryless policy lacks; stacking only those keeps
    demonstrations and rollout buffers several times smaller. A stacked key's entry is
    ``(stack_size, *shape)``, its bounds repeated, as ``FrameStackObservation`` gives it;
    at the start of an episode the reset frame fills the stack (its
    ``padding_type="reset"``).

    Parameters
    ----------
    env:
        An env with a Dict observation space of Box entries.
    stack_size:
        Frames per stacked key, at least 2.
    keys:
        The keys to stack; None: all.
    exclude:
        Keys not to stack even if ``keys`` names them or is None (e.g. ``("contact_heatmap",)``).
    """

    def __init__(
        self,
        env: gym.Env,
        stack_size: int,
        keys: tuple[str, ...] | list[str] | None = None,
        exclude: tuple[str, ...] | list[str] = (),
    ):
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, spaces.Dict):
            raise TypeError(f"FrameStackKeys needs a Dict observation space, got {space}")
        if int(stack_size) != stack_size or stack_size < 2:
            raise ValueError(f"stack_size must be an integer of at least 2, got {stack_size}")
        names = list(space.spaces)
        for key in [*(keys or ()), *exclude]:
            if key not in space.spaces:
                raise ValueError(f"FrameStackKeys: no observation key {key!r} (keys: {names})")
        self.stack_size = int(stack_size)
        self.keys = tuple(k for k in (names if keys is None else keys) if k not in exclude)
        if not self.keys:
            raise ValueError("FrameStackKeys: no key left to stack")
        entries = dict(space.spaces)
        for key in self.keys:
            box = space[key]
            if not isinstance(box, spaces.Box):
                raise TypeError(f"FrameStackKeys stacks Box entries; {key!r} is {box}")
            low = np.broadcast_to(box.low, (self.stack_size, *box.shape))
            high = np.broadcast_to(box.high, (self.stack_size, *box.shape))
            entries[key] = spaces.Box(low, high, dtype=box.dtype)
        self.observation_space = spaces.Dict(entries)
        self._frames: dict[str, deque[np.ndarray]] = {}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._frames = {
            k: deque([np.array(obs[k])] * self.stack_size, maxlen=self.stack_size)
            for k in self.keys
        }
        return self._stacked(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        for key in self.keys:
            self._frames[key].append(np.array(obs[key]))  # the oldest frame drops out
        return self._stacked(obs), reward, terminated, truncated, info

    def _stacked(self, obs: dict) -> dict:
        out = dict(obs)
        for key in self.keys:
            out[key] = np.stack(self._frames[key]).astype(
                self.observation_space[key].dtype, copy=False
            )
        return out

    def newest(self, obs: dict) -> dict:
        """The current frame of a stacked observation: each stacked key's last entry."""
        return {k: (v[-1] if k in self.keys else v) for k, v in obs.items()}


class MaskProprio(gym.ObservationWrapper):
    """Zero named parts of ``obs["proprio"]`` (``PROPRIO_SLICES``: ``"qpos"``, ``"qvel"``,
    ``"ee_pos"``, ``"ee_quat"``), keeping its shape.

    At a book's first touch on a neighbour's edge the joint velocities tell the side of the
    gap nearly as often as the contacts do (``examples/gap_side_probe.py``): an agent
    without contact observations feels the touch through its arm. Masking ``"qvel"`` takes
    that channel away from every agent alike, so the contacts are what shows the touch. The
    shape stays, so code that reads the other parts by their slices (the scripted
    baselines) reads them unchanged.
    """

    def __init__(self, env: gym.Env, parts: tuple[str, ...] | list[str] = ("qvel",)):
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, spaces.Dict) or "proprio" not in space.spaces:
            raise TypeError("MaskProprio needs a Dict observation with 'proprio'")
        unknown = [p for p in parts if p not in PROPRIO_SLICES]
        if unknown or not parts:
            raise ValueError(
                f"MaskProprio parts must be some of {sorted(PROPRIO_SLICES)}, got {list(parts)}"
            )
        self.parts = tuple(parts)
        self._mask = np.ones(space["proprio"].shape, bool)
        for part in self.parts:
            self._mask[PROPRIO_SLICES[part]] = False

    def observation(self, observation: dict) -> dict:
        out = dict(observation)
        out["proprio"] = observation["proprio"] * self._mask  # same dtype: the mask is bool
        return out


#: The keys :class:`Im2ContactObservation` adds, which :class:`BlindContacts` blanks.
CONTACT_KEYS = ("contact_heatmap", "contact_points")


class BlindContacts(gym.ObservationWrapper):
    """Show the agent no contact at any frame: ``contact_heatmap`` and ``contact_points``
    are all zeros, the values :class:`Im2ContactObservation` gives at a frame without
    contact (with ``source="ground_truth"``; the model's probability map is never exactly
    zero, so for a model-fed agent zeros are fainter than any frame it trained on).

    A test-time ablation: evaluated blind, an agent trained with contact observations shows
    how much of its success it owes to them (an agent that ignores them does as well blind).
    Wrap :class:`Im2ContactObservation` directly, below :class:`ContactMemory` and
    :class:`ContactOffsets`, so that what those derive from the points is blank too. The
    spaces stay, and ``info`` (the ground truth, the online metrics) is untouched.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        space = env.observation_space
        keys = space.spaces if isinstance(space, spaces.Dict) else {}
        missing = [k for k in CONTACT_KEYS if k not in keys]
        if missing:
            raise TypeError(
                f"BlindContacts blanks {list(CONTACT_KEYS)}, and the observation lacks "
                f"{missing}: wrap an Im2ContactObservation"
            )
        self._blank = {k: np.zeros(space[k].shape, space[k].dtype) for k in CONTACT_KEYS}

    def observation(self, observation: dict) -> dict:
        out = dict(observation)
        out.update({k: v.copy() for k, v in self._blank.items()})
        return out


#: The observation key :class:`PrivilegedState` adds.
PRIVILEGED_KEY = "privileged"


class PrivilegedState(gym.ObservationWrapper):
    """Add ``obs["privileged"]``: the task env's ``privileged_state()`` (float32, its
    ``PRIVILEGED_FIELDS`` in order; e.g. on the book tasks the gap's true position from the
    book, in m), what the simulator knows and a robot would not.

    It is for an asymmetric actor-critic (:class:`policies.asymmetric.AsymmetricPolicy`),
    whose critic reads it during training while the actor never does: a value function that
    knows where the gap is judges the agent's actions more sharply than one that must guess
    it, and the trained policy still runs on what a robot sees. Apply it after any masking
    (a frame stack on top stacks it as it stacks the rest), so nothing but the critic's own
    input changes.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, spaces.Dict):
            raise TypeError("PrivilegedState needs a Dict observation")
        if PRIVILEGED_KEY in space.spaces:
            raise ValueError(f"the observation already has {PRIVILEGED_KEY!r}")
        fields = getattr(env.unwrapped, "PRIVILEGED_FIELDS", ())
        if not fields:
            raise TypeError(
                f"PrivilegedState: {type(env.unwrapped).__name__} has no privileged state "
                "(a task env with PRIVILEGED_FIELDS and privileged_state())"
            )
        self.fields = tuple(fields)
        self.observation_space = spaces.Dict(
            {
                **space.spaces,
                PRIVILEGED_KEY: spaces.Box(-np.inf, np.inf, (len(self.fields),), np.float32),
            }
        )

    def observation(self, observation: dict) -> dict:
        state = np.asarray(self.env.unwrapped.privileged_state(), dtype=np.float32)
        if state.shape != (len(self.fields),):
            raise RuntimeError(
                f"privileged_state() gave shape {state.shape}, expected ({len(self.fields)},)"
            )
        return {**observation, PRIVILEGED_KEY: state}
