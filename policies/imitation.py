"""Behaviour cloning of a scripted teacher into an SB3 PPO policy (a warm start for PPO).

PPO explores with Gaussian noise around its mean action; a search that pays only once it
succeeds (lift the book off the row, move it over the gap the touch showed, set it down)
is rarely stumbled on that way. The task's scripted baseline already performs it, so its
episodes can start the policy off: :func:`collect_demonstrations` runs a *teacher* (any
``teacher(obs, info) -> action`` in the env's own units, e.g. a
:data:`policies.scripted.SCRIPTED_POLICIES` controller with the simulator's contacts) in the
agent's env and records what the *agent* would see; :func:`behaviour_clone` fits the PPO
policy's Gaussian to the teacher's actions (maximum likelihood, so its state-independent
std shrinks to the teacher's residual) and its value head to the discounted returns, in
the observation and reward scale of the training's ``VecNormalize``;
:class:`CloneRegularizer` keeps that loss in PPO's training, with a fading weight.

The teacher may see more than the agent (it reads ``info["contacts"]``): agents with
different observations can then be warm-started from the same demonstrations, and differ
only in what they are given to imitate it with.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecNormalize
from tqdm.auto import tqdm

Teacher = Callable[[dict, dict], np.ndarray]


@dataclass
class Demonstrations:
    """Frames of teacher episodes as the agent sees them.

    Attributes
    ----------
    obs:
        Per observation key, the (N, ...) stacked observations the actions were taken in.
    actions:
        (N, action_dim) the teacher's actions in the agent's action units (the env's
        action space after its wrappers, e.g. [-1, 1] under ``RescaleAction``), clipped to
        that space.
    rewards:
        (N,) the env's (unnormalized) reward of each frame.
    episode_ends:
        (N,) True at the last frame of each episode (terminated or truncated).
    terminated:
        (N,) True where the episode ended in a terminal state (no bootstrap beyond it).
    successes:
        Per episode, ``info["is_success"]`` at its end.
    seeds:
        Per episode, the reset seed.
    """

    obs: dict[str, np.ndarray]
    actions: np.ndarray
    rewards: np.ndarray
    episode_ends: np.ndarray
    terminated: np.ndarray
    successes: list[bool]
    seeds: list[int]

    def __len__(self) -> int:
        return len(self.actions)

    @property
    def success_rate(self) -> float:
        return float(np.mean(self.successes)) if self.successes else 0.0

    def episodes(self, keep: Sequence[bool]) -> Demonstrations:
        """The demonstrations of the episodes where ``keep`` (one flag per episode) is True,
        their frames in order; ``ValueError`` if none is kept or the flags do not match the
        episodes."""
        keep = [bool(k) for k in keep]
        if len(keep) != len(self.successes):
            raise ValueError(f"episodes: {len(keep)} flags for {len(self.successes)} episodes")
        if not any(keep):
            raise ValueError("episodes: no episode kept")
        # Episode index of each frame: the ends seen before it.
        episode = np.concatenate([[0], np.cumsum(self.episode_ends)[:-1]]).astype(int)
        frames = np.asarray(keep)[episode]
        return Demonstrations(
            obs={k: v[frames] for k, v in self.obs.items()},
            actions=self.actions[frames],
            rewards=self.rewards[frames],
            episode_ends=self.episode_ends[frames],
            terminated=self.terminated[frames],
            successes=[s for s, k in zip(self.successes, keep, strict=True) if k],
            seeds=[s for s, k in zip(self.seeds, keep, strict=True) if k],
        )

    def successful(self) -> Demonstrations:
        """The successful episodes only (:meth:`episodes`), for filtered behaviour cloning.
        On the NoSlide warm start it cloned worse than all episodes (docs/rl_results.md)."""
        return self.episodes(self.successes)

    def returns_to_go(self, gamma: float) -> np.ndarray:
        """(N,) discounted return from each frame to its episode's end (no bootstrap)."""
        out = np.zeros(len(self), dtype=np.float64)
        running = 0.0
        for i in range(len(self) - 1, -1, -1):
            if self.episode_ends[i]:
                running = 0.0
            running = self.rewards[i] + gamma * running
            out[i] = running
        return out


def collect_demonstrations(
    env: gym.Env,
    teacher: Teacher,
    seeds: Sequence[int],
    action_scale: float | np.ndarray = 1.0,
    reset_teacher: Callable[[], None] | None = None,
    progress: bool = True,
    actor: Callable[[dict], np.ndarray] | None = None,
    sync_teacher: Callable[[], None] | None = None,
    memory_budget: int | None = None,
) -> Demonstrations:
    """Run ``teacher`` for one episode per seed in ``env`` and record the agent's view.

    With an ``actor`` (DAgger) the actor's actions are executed and the teacher only labels
    the frames the actor leads it to: the demonstrations then hold the teacher's answer in
    the states the agent itself reaches, which teacher-driven episodes never show it.

    Parameters
    ----------
    env:
        The env as the agent sees it (its wrappers included); its observations are stored.
    teacher:
        ``teacher(obs, info) -> action`` in the units of ``action_scale`` times the agent's
        action (e.g. metres per frame for a book-insertion controller under
        ``RescaleAction``: ``action_scale`` is then the raw bound, 0.02 m).
    seeds:
        Reset seeds, one episode each. Use training seeds, never evaluation ones.
    action_scale:
        The teacher's action divided by this is the agent's (clipped to the agent's space).
    reset_teacher:
        Called before each episode (e.g. ``policy.reset``); None: nothing.
    progress:
        Show a progress bar.
    actor:
        ``actor(obs) -> action`` in the agent's units, executed instead of the teacher's
        (e.g. the cloned policy's mean action); None: the teacher acts.
    sync_teacher:
        Called after each reset and step, before the teacher labels the frame (e.g. a
        scripted controller's :meth:`~policies.scripted._TargetPolicy.sync_target`, so that
        its integrated target is the one the actor's actions moved); None: nothing.
    memory_budget:
        Bytes the stored observations may take; None: the memory available when the call
        starts (Linux; elsewhere unchecked). Observations grow large under a frame stack
        (8 frames of the ground-truth agent's 45x55 heatmap and vectors: 82 kB a frame,
        2.4 GB for 1,000 book-insertion episodes), so the total is projected from the
        first episodes and a ``MemoryError`` naming it is raised before the machine runs
        out, instead of the process being killed.
    """
    space = env.action_space
    if not isinstance(space, gym.spaces.Box):
        raise TypeError(f"collect_demonstrations needs a Box action space, got {space}")
    if not isinstance(env.observation_space, gym.spaces.Dict):
        raise TypeError(
            f"collect_demonstrations needs a Dict observation space, got {env.observation_space}"
        )
    if len(seeds) == 0:
        raise ValueError("collect_demonstrations needs at least one seed")
    scale = np.asarray(action_scale, dtype=np.float64)
    if np.any(scale <= 0):
        raise ValueError(f"action_scale must be positive, got {action_scale}")
    budget = available_memory() if memory_budget is None else memory_budget
    keys = tuple(env.observation_space.spaces)
    episodes: dict[str, list[np.ndarray]] = {k: [] for k in keys}  # one array per episode
    stored = 0  # bytes of observations held
    actions, rewards, ends, terminals, successes = [], [], [], [], []
    for n, seed in enumerate(tqdm(seeds, desc="demonstrations", disable=not progress)):
        if reset_teacher is not None:
            reset_teacher()
        obs, info = env.reset(seed=int(seed))
        frames: dict[str, list[np.ndarray]] = {k: [] for k in keys}
        done = False
        while not done:
            if sync_teacher is not None:
                sync_teacher()
            action = np.asarray(teacher(obs, info), dtype=np.float64) / scale
            action = np.clip(action, space.low, space.high).astype(space.dtype)
            for key in frames:
                frames[key].append(np.asarray(obs[key]))
            executed = action if actor is None else np.asarray(actor(obs), dtype=space.dtype)
            obs, reward, terminated, truncated, info = env.step(executed)
            done = bool(terminated or truncated)
            actions.append(action)
            rewards.append(float(reward))
            ends.append(done)
            terminals.append(bool(terminated))
        successes.append(bool(info.get("is_success", False)))
        for key in keys:
            episodes[key].append(np.stack(frames[key]))
            stored += episodes[key][-1].nbytes
        _check_memory(stored, n + 1, len(seeds), budget)
    return Demonstrations(
        obs={k: _concatenate_consuming(episodes[k]) for k in keys},
        actions=np.stack(actions),
        rewards=np.asarray(rewards, dtype=np.float64),
        episode_ends=np.asarray(ends),
        terminated=np.asarray(terminals),
        successes=successes,
        seeds=[int(s) for s in seeds],
    )


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (Linux ``MemAvailable``); None where
    ``/proc/meminfo`` cannot be read."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


#: Episodes collected before their observations' bytes are projected to the whole run.
_PROJECT_AFTER = 10


def _check_memory(stored: int, done: int, total: int, budget: int | None) -> None:
    """``MemoryError`` when ``done`` of ``total`` episodes holding ``stored`` bytes project
    past ``budget`` (checked from the :data:`_PROJECT_AFTER`-th episode on)."""
    if budget is None or done < min(_PROJECT_AFTER, total):
        return
    projected = stored / done * total
    if projected > budget:
        raise _too_large(
            f"demonstrations: {total} episodes would hold about {projected / _GIB:.1f} GiB of "
            f"observations ({stored / done / 2**20:.0f} MiB an episode so far)",
            budget,
        )


_GIB = 2.0**30


def _too_large(what: str, budget: int) -> MemoryError:
    """The ``MemoryError`` of demonstrations that would not fit: ``what`` they would take,
    against the ``budget`` bytes available, and what to do about it."""
    return MemoryError(
        f"{what}, more than the {budget / _GIB:.1f} GiB available; collect fewer episodes "
        "or a smaller observation (a shorter frame stack)"
    )


def _concatenate_consuming(parts: list[np.ndarray]) -> np.ndarray:
    """``np.concatenate(parts)``, emptying ``parts`` as it copies: the result's pages are
    written as the parts are freed, so the peak stays near one copy, not two."""
    out = np.empty((sum(len(p) for p in parts), *parts[0].shape[1:]), parts[0].dtype)
    start = 0
    parts.reverse()
    while parts:
        part = parts.pop()
        out[start : start + len(part)] = part
        start += len(part)
    return out


def normalize_vectors(venv: VecNormalize, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``venv.normalize_obs`` on the keys it normalizes, the others passed through.

    VecNormalize deep-copies every key it is given; the maps it leaves alone can hold
    gigabytes of demonstrations, so only the normalized keys are handed to it.
    """
    out = dict(obs)
    if venv.norm_obs:
        out.update(venv.normalize_obs({k: obs[k] for k in venv.norm_obs_keys or []}))
    return out


def merge(parts: Sequence[Demonstrations], memory_budget: int | None = None) -> Demonstrations:
    """One set of demonstrations holding all frames of ``parts``, in order.

    The result is a new copy beside ``parts`` (DAgger merges its rounds into demonstrations
    of gigabytes under a frame stack), so a ``MemoryError`` naming the size is raised when
    it would not fit in ``memory_budget`` bytes (None: the memory available now; Linux,
    elsewhere unchecked), instead of the process being killed.
    """
    if not parts:
        raise ValueError("merge needs at least one set of demonstrations")
    keys = set(parts[0].obs)
    if any(set(p.obs) != keys for p in parts):
        raise ValueError("merge: the demonstrations have different observation keys")
    budget = available_memory() if memory_budget is None else memory_budget
    needed = sum(a.nbytes for p in parts for a in (*p.obs.values(), p.actions, p.rewards))
    if budget is not None and needed > budget:
        raise _too_large(
            f"merge: {sum(len(p) for p in parts)} frames of demonstrations would take "
            f"{needed / _GIB:.1f} GiB beside the {len(parts)} sets merged",
            budget,
        )
    return Demonstrations(
        obs={k: np.concatenate([p.obs[k] for p in parts]) for k in parts[0].obs},
        actions=np.concatenate([p.actions for p in parts]),
        rewards=np.concatenate([p.rewards for p in parts]),
        episode_ends=np.concatenate([p.episode_ends for p in parts]),
        terminated=np.concatenate([p.terminated for p in parts]),
        successes=[s for p in parts for s in p.successes],
        seeds=[s for p in parts for s in p.seeds],
    )


def fit_normalizer(venv: VecNormalize, demos: Demonstrations, gamma: float) -> None:
    """Update ``venv``'s observation and return statistics with the demonstrations (on a
    fresh VecNormalize, whose counts are ~0, that sets them).

    PPO then starts with the scale the cloned policy was fitted in, and VecNormalize's
    running update goes on from there. The return statistics follow VecNormalize's own
    rule (the running discounted sum of rewards, restarted at episode ends).
    """
    for key in venv.norm_obs_keys or []:
        venv.obs_rms[key].update(demos.obs[key].astype(np.float64))
    if venv.norm_reward:
        running, discounted = 0.0, np.empty(len(demos))
        for i, reward in enumerate(demos.rewards):
            running = running * gamma + reward
            discounted[i] = running
            if demos.episode_ends[i]:
                running = 0.0
        venv.ret_rms.update(discounted)


CLONE_LR_SCHEDULES = ("constant", "cosine")
"""The step-size schedules :func:`behaviour_clone` knows."""
CLONE_LEARNING_RATE = 1e-3
""":func:`behaviour_clone`'s default Adam step size (the peak of its cosine schedule)."""


@dataclass
class CloneReport:
    """What :func:`behaviour_clone` fitted: per epoch, the mean losses over its batches,
    the policy's action std (normalized action units) and the step size it ended at."""

    policy_nll: list[float]
    value_mse: list[float]
    action_std: list[float]
    learning_rate: list[float] = field(default_factory=list)


def behaviour_clone(
    model: PPO,
    venv: VecNormalize,
    demos: Demonstrations,
    epochs: int = 30,
    batch_size: int = 256,
    learning_rate: float = CLONE_LEARNING_RATE,
    value_weight: float = 0.5,
    seed: int = 0,
    progress: bool = True,
    fit_normalization: bool = True,
    lr_schedule: str = "constant",
) -> CloneReport:
    """Fit ``model``'s policy to the demonstrations (in ``venv``'s normalization).

    The loss per batch is the negative log-likelihood of the teacher's actions under the
    policy's Gaussian plus ``value_weight`` times the squared error of the value head
    against the discounted returns-to-go (``model.gamma``, scaled as VecNormalize scales
    rewards). Calls :func:`fit_normalizer` first unless ``fit_normalization`` is False
    (later DAgger rounds keep the scale the policy was first fitted in). A fresh Adam
    optimizer is used, so PPO's own optimizer state is untouched. ``lr_schedule``
    "cosine" anneals its step size from ``learning_rate`` to 0 over the fit's batches
    (``torch.optim.lr_scheduler.CosineAnnealingLR``), so the last epochs settle into a
    minimum instead of jumping about it; "constant" keeps ``learning_rate`` throughout.

    Raises
    ------
    ValueError
        For a recurrent policy (its state would need whole sequences), or demonstrations
        whose keys or action shape differ from the model's spaces.
    """
    policy = model.policy
    if hasattr(policy, "lstm_actor"):
        raise ValueError("behaviour_clone fits feed-forward PPO policies, not recurrent ones")
    space = model.observation_space
    missing = set(space.spaces) - set(demos.obs)
    if missing:
        raise ValueError(f"demonstrations lack the observation keys {sorted(missing)}")
    if demos.actions.shape[1:] != model.action_space.shape:
        raise ValueError(
            f"demonstration actions have shape {demos.actions.shape[1:]}, the model's "
            f"action space {model.action_space.shape}"
        )
    if epochs < 1 or batch_size < 1:
        raise ValueError(f"epochs and batch_size must be at least 1, got {epochs}, {batch_size}")
    if lr_schedule not in CLONE_LR_SCHEDULES:
        raise ValueError(f"lr_schedule must be one of {CLONE_LR_SCHEDULES}, got {lr_schedule!r}")
    if fit_normalization:
        fit_normalizer(venv, demos, model.gamma)
    obs = normalize_vectors(venv, {k: demos.obs[k] for k in space.spaces})
    returns = demos.returns_to_go(model.gamma)
    if venv.norm_reward:
        returns = returns / np.sqrt(venv.ret_rms.var + venv.epsilon)
    obs_t = {k: torch.as_tensor(np.asarray(v), dtype=torch.float32) for k, v in obs.items()}
    actions_t = torch.as_tensor(demos.actions, dtype=torch.float32)
    returns_t = torch.as_tensor(returns, dtype=torch.float32)
    optimizer = torch.optim.Adam(policy.parameters(), lr=learning_rate)
    batches_per_epoch = -(-len(demos) // batch_size)
    scheduler = (
        torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=epochs * batches_per_epoch)
        if lr_schedule == "cosine"
        else None
    )
    generator = torch.Generator().manual_seed(seed)
    report = CloneReport([], [], [])
    policy.set_training_mode(True)
    for _ in tqdm(range(epochs), desc="behaviour cloning", disable=not progress):
        order = torch.randperm(len(demos), generator=generator)
        nll_sum = mse_sum = 0.0
        batches = 0
        for start in range(0, len(demos), batch_size):
            idx = order[start : start + batch_size]
            values, log_prob, _ = policy.evaluate_actions(
                {k: v[idx] for k, v in obs_t.items()}, actions_t[idx]
            )
            nll = -log_prob.mean()
            mse = torch.nn.functional.mse_loss(values.flatten(), returns_t[idx])
            loss = nll + value_weight * mse
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), model.max_grad_norm)
            optimizer.step()
            if scheduler is not None:
                scheduler.step()
            nll_sum += nll.item()
            mse_sum += mse.item()
            batches += 1
        report.policy_nll.append(nll_sum / batches)
        report.value_mse.append(mse_sum / batches)
        report.action_std.append(torch.exp(policy.log_std.detach()).mean().item())
        report.learning_rate.append(optimizer.param_groups[0]["lr"])
    policy.set_training_mode(False)
    return report


@dataclass
class DaggerRound:
    """One round of :func:`dagger`: how the policy did in the episodes it drove (training
    seeds), and the fit on all demonstrations so far."""

    round: int
    seeds: list[int]
    policy_success_rate: float
    frames: int
    final_policy_nll: float


def dagger(
    model: PPO,
    venv: VecNormalize,
    env: gym.Env,
    teacher: Teacher,
    demos: Demonstrations,
    rounds: int,
    episodes: int,
    first_seed: int,
    action_scale: float | np.ndarray = 1.0,
    epochs: int = 10,
    reset_teacher: Callable[[], None] | None = None,
    sync_teacher: Callable[[], None] | None = None,
    seed: int = 0,
    progress: bool = True,
) -> tuple[Demonstrations, list[DaggerRound]]:
    """DAgger (Ross et al., 2011) after :func:`behaviour_clone`: ``rounds`` times, let the
    cloned policy's mean action drive ``episodes`` episodes while the teacher labels their
    frames, add them to the demonstrations and fit the policy again on all of them.

    Episode ``i`` of round ``r`` (from 0) resets with seed ``first_seed + r * episodes + i``;
    pass training seeds. The normalization stays as the first fit set it. Returns the
    demonstrations with all rounds added and a report per round.
    """
    if rounds < 0 or episodes < 1:
        raise ValueError(f"dagger needs rounds >= 0 and episodes >= 1, got {rounds}, {episodes}")

    def actor(obs: dict) -> np.ndarray:
        action, _ = model.predict(normalize_vectors(venv, obs), deterministic=True)
        return action

    log = []
    for r in range(rounds):
        seeds = [first_seed + r * episodes + i for i in range(episodes)]
        driven = collect_demonstrations(
            env, teacher, seeds, action_scale, reset_teacher, progress, actor, sync_teacher
        )
        demos = merge([demos, driven])
        report = behaviour_clone(
            model,
            venv,
            demos,
            epochs=epochs,
            seed=seed + r + 1,
            progress=progress,
            fit_normalization=False,
        )
        log.append(
            DaggerRound(r + 1, seeds, driven.success_rate, len(demos), report.policy_nll[-1])
        )
    return demos, log


class CloneRegularizer(BaseCallback):
    """Keep the behaviour-cloning loss in PPO's training (PPO+BC, after DAPG, Rajeswaran et
    al., 2018): after each PPO update, ``batches`` gradient steps on ``coef`` times the
    negative log-likelihood of the teacher's actions, ``coef`` decaying by ``decay`` per
    update.

    A small PPO step size alone keeps a cloned policy from being torn down early, but lets
    it drift from what it cloned; the term pulls it back toward the teacher on the teacher's
    frames and fades as PPO's own returns take over. The steps use the model's own
    optimizer (PPO's learning rate and Adam state) and run between rollouts, so PPO's KL
    check compares each update's policy with the one that collected its rollout. The
    demonstrations are normalized with ``venv``'s running statistics at each step. Updates
    made while :class:`CriticWarmup` holds the policy are not the policy's: the term waits
    for the first one after it, and its decay starts there.

    Parameters
    ----------
    demos:
        Demonstrations in the agent's observation and action spaces.
    venv:
        The training's VecNormalize.
    coef:
        Weight of the first update's loss.
    decay:
        Factor on the weight per update (1: constant).
    batches, batch_size:
        Gradient steps per update and frames per step.
    seed:
        Seed of the minibatch draws.
    """

    def __init__(
        self,
        demos: Demonstrations,
        venv: VecNormalize,
        coef: float = 1.0,
        decay: float = 0.95,
        batches: int = 10,
        batch_size: int = 256,
        seed: int = 0,
    ):
        super().__init__()
        if coef < 0 or not 0 <= decay <= 1 or batches < 1 or batch_size < 1:
            raise ValueError(
                f"CloneRegularizer needs coef >= 0, 0 <= decay <= 1, batches and batch_size "
                f">= 1; got {coef}, {decay}, {batches}, {batch_size}"
            )
        if len(demos) == 0:
            raise ValueError("CloneRegularizer needs at least one demonstration frame")
        self.demos, self.venv = demos, venv
        self.coef, self.decay = coef, decay
        self.batches, self.batch_size = batches, batch_size
        self.rng = np.random.default_rng(seed)
        self.updates = 0  # PPO updates since training started
        self.history: list[tuple[float, float]] = []  # (weight, mean NLL) per update

    def _on_training_start(self) -> None:
        self._rollouts = 0  # rollouts started in this learn() call

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        # SB3's on-policy loop alternates collect_rollouts and train(): every rollout but
        # the first of a learn() call starts right after an update.
        self._rollouts += 1
        if self._rollouts == 1:
            return
        policy = self.model.policy
        if not any(p.requires_grad for p in policy.action_net.parameters()):
            return  # the policy is held (CriticWarmup): that update was not the policy's
        self.updates += 1
        weight = self.coef * self.decay ** (self.updates - 1)
        if weight == 0:
            return
        keys = tuple(self.model.observation_space.spaces)
        nll_sum = 0.0
        policy.set_training_mode(True)
        for _ in range(self.batches):
            idx = self.rng.integers(0, len(self.demos), size=self.batch_size)
            obs = normalize_vectors(self.venv, {k: self.demos.obs[k][idx] for k in keys})
            obs_t = {k: torch.as_tensor(np.asarray(v), dtype=torch.float32) for k, v in obs.items()}
            actions = torch.as_tensor(self.demos.actions[idx], dtype=torch.float32)
            _, log_prob, _ = policy.evaluate_actions(obs_t, actions)
            nll = -log_prob.mean()
            policy.optimizer.zero_grad()
            (weight * nll).backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), self.model.max_grad_norm)
            policy.optimizer.step()
            nll_sum += nll.item()
        policy.set_training_mode(False)
        self.history.append((weight, nll_sum / self.batches))
        self.logger.record("bc/weight", weight)
        self.logger.record("bc/policy_nll", nll_sum / self.batches)


class CriticWarmup(BaseCallback):
    """Train only PPO's value function for the first ``steps`` env steps of ``learn()``.

    A cloned policy acts like its teacher, but its value head was fitted to the teacher's
    returns, not to the clone's (which fail where the teacher did not): PPO's first
    advantages then carry that error, and policy steps on them can undo what cloning gave
    (on the NoSlide warm start the heads explained half or more of the clone's return
    variance from the start, and the warm-up did not lift the agents: docs/rl_results.md). During the warm-up the actor's parameters (the shared
    features extractor, the policy MLP, the action head and its log std) get no gradient,
    so each update fits the value function to the clone's own rollouts and the policy
    stays the clone; ``venv``'s normalization statistics, when given, are held too (from
    the first rollout: the reset ``learn()`` starts with comes before any callback), so the
    clone keeps the inputs it was fitted on. From the first rollout ending past ``steps``
    PPO trains as usual (and ``venv`` updates its statistics again if it did before).

    Parameters
    ----------
    steps:
        Env steps (all envs together) of the warm-up, counted from the start of ``learn()``;
        rollouts are whole, so it ends with the first rollout that passes ``steps``.
    venv:
        The training's VecNormalize whose statistics are held meanwhile; None: not held.
    """

    def __init__(self, steps: int, venv: VecNormalize | None = None):
        super().__init__()
        if steps < 1:
            raise ValueError(f"CriticWarmup needs steps >= 1, got {steps}")
        self.steps, self.venv = int(steps), venv
        self.warming = False
        self.updates = 0  # critic-only updates done

    def actor_parameters(self) -> list[torch.nn.Parameter]:
        """The policy's parameters outside the value function's own path."""
        policy = self.model.policy
        if not hasattr(policy, "mlp_extractor") or hasattr(policy, "lstm_actor"):
            raise ValueError("CriticWarmup holds feed-forward actor-critic policies only")
        critic = [*policy.mlp_extractor.value_net.parameters(), *policy.value_net.parameters()]
        if not policy.share_features_extractor:
            critic += list(policy.vf_features_extractor.parameters())
        ids = {id(p) for p in critic}
        return [p for p in policy.parameters() if id(p) not in ids]

    def _hold(self, on: bool) -> None:
        for p in self.actor_parameters():
            p.requires_grad_(not on)
        self.warming = on

    def _on_training_start(self) -> None:
        self._venv_trains = None if self.venv is None else self.venv.training
        self._hold(True)
        if self.venv is not None:
            self.venv.training = False

    def _on_step(self) -> bool:
        return True

    def _release(self) -> None:
        self._hold(False)
        if self.venv is not None:
            self.venv.training = self._venv_trains

    def _on_rollout_end(self) -> None:
        # Called after collecting and before the update that uses this rollout.
        if self.warming and self.model.num_timesteps > self.steps:
            self._release()
        elif self.warming:
            self.updates += 1
        self.logger.record("train/critic_warmup", float(self.warming))

    def _on_training_end(self) -> None:
        if self.warming:  # learn() ended inside the warm-up: leave the policy trainable
            self._release()
