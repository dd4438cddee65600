"""Environment construction, vectorization and exact snapshots (for bit-exact resume).

Vector envs use Gymnasium's ``SAME_STEP`` autoreset: when an episode ends, ``step`` returns the first
observation of the next episode and puts the last one in ``info["final_obs"]``, so the engine can bootstrap a
truncated episode from the value of its true final state.
"""

from __future__ import annotations

import copy
import difflib
import inspect
import json
import re
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import load_env_creator
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv, VectorEnv
from gymnasium.vector.utils import concatenate, iterate

from hatrl.errors import ConfigError

_SIMPLE = (int, float, bool, np.ndarray, np.generic)


def check_task(task: str) -> None:
    """Raise a ConfigError naming near matches when ``task`` is not a registered Gymnasium id."""
    import hatrl  # noqa: F401  (registers the hatrl tasks)

    if task in gym.registry:
        return
    near = difflib.get_close_matches(task, list(gym.registry), n=5, cutoff=0.5)
    hint = f" Did you mean: {', '.join(near)}?" if near else " Run `hatrl tasks` to list them."
    raise ConfigError(f"unknown task id {task!r}.{hint}")


class SnapshotWrapper(gym.Wrapper):
    """Outermost wrapper that can save and restore the complete state of the env chain below it.

    Saved: the simple attributes (numbers, numpy arrays) of every wrapper and of the base env (e.g. TimeLimit's
    elapsed steps, CartPole's state), the base env's ``np_random`` state, MuJoCo's whole ``MjData``, and
    whatever the base env returns from ``hatrl_get_state()`` (goals, terrain: the hatrl tasks implement it).
    """

    hatrl_pending_state: Any = None

    def hatrl_snapshot(self) -> dict[str, Any]:
        layers = []
        env: Any = self.env
        while True:
            layers.append({k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in vars(env).items()
                           if isinstance(v, _SIMPLE) and not k.startswith("__")})
            if not isinstance(env, gym.Wrapper):
                break
            env = env.env
        base = env
        snap: dict[str, Any] = {"layers": layers, "np_random": None, "mujoco": None, "extra": None}
        if hasattr(base, "np_random"):  # every Gymnasium env (the getter seeds one if the env was never reset)
            snap["np_random"] = base.np_random.bit_generator.state
        if hasattr(base, "model") and hasattr(base, "data"):
            # The whole MjData, derived quantities and solver warm start included: envs read derived fields
            # (e.g. body xpos before a step) and mj_setState + mj_forward would not reproduce them bit for bit.
            snap["mujoco"] = copy.deepcopy(base.data)
        if hasattr(base, "hatrl_get_state"):
            snap["extra"] = base.hatrl_get_state()
        return snap

    def hatrl_restore(self, snap: dict[str, Any] | None = None) -> None:
        snap = self.hatrl_pending_state if snap is None else snap
        self.hatrl_pending_state = None
        env: Any = self.env
        layers = []
        while True:
            layers.append(env)
            if not isinstance(env, gym.Wrapper):
                break
            env = env.env
        base = env
        for obj, attrs in zip(layers, snap["layers"], strict=True):
            for k, v in attrs.items():
                setattr(obj, k, v.copy() if isinstance(v, np.ndarray) else v)
        if snap["np_random"] is not None:
            rng = np.random.Generator(np.random.PCG64())
            rng.bit_generator.state = snap["np_random"]
            base.np_random = rng
        if snap["extra"] is not None:
            base.hatrl_set_state(snap["extra"])
        if snap["mujoco"] is not None:
            import mujoco

            mujoco.mj_copyData(base.data, base.model, snap["mujoco"])


def _numeric_params(task: str) -> dict[str, Any]:
    """The keywords of ``task``'s constructor that take a number (annotated int/float and not bool, or with a
    numeric default), with their defaults; empty where the constructor cannot be inspected."""
    entry = gym.spec(task).entry_point
    try:
        creator = load_env_creator(entry) if isinstance(entry, str) else entry
        params = inspect.signature(creator).parameters.values()
    except (TypeError, ValueError, ImportError, AttributeError):
        return {}
    out = {}
    for p in params:
        ann = p.annotation if isinstance(p.annotation, str) else getattr(p.annotation, "__name__", "")
        if ann and ann is not inspect.Parameter.empty:
            numeric = re.search(r"\b(int|float)\b", ann) is not None and re.search(r"\bbool\b", ann) is None
        else:
            numeric = isinstance(p.default, int | float) and not isinstance(p.default, bool)
        if numeric:
            out[p.name] = p.default
    return out


def check_env_kwargs(task: str, env_kwargs: dict[str, Any]) -> None:
    """Refuse a boolean for a numeric keyword of ``task``: Python takes ``True`` for 1, so ``{"goal_radius":
    true}`` trained silently with goals 1 m away."""
    bools = [k for k, v in env_kwargs.items() if isinstance(v, bool)]
    if not bools:
        return
    numeric = _numeric_params(task)
    for k in bools:
        if k in numeric:
            default = numeric[k]
            example = default if isinstance(default, int | float) and not isinstance(default, bool) else 1.0
            raise ConfigError(f"bad --env-kwargs for {task}: {k} takes a number, got {json.dumps(env_kwargs[k])} "
                              f"(e.g. {{\"{k}\": {json.dumps(example)}}}"
                              + (", its default)" if example is default else ")"))


def env_factory(task: str, env_kwargs: dict[str, Any]) -> Callable[[], gym.Env]:
    def make() -> gym.Env:
        import hatrl  # noqa: F401  (registers the hatrl tasks in subprocesses too)

        try:
            # The passive checker re-validates spaces on the first steps only; check_env runs in the tests instead.
            env = gym.make(task, disable_env_checker=True, **env_kwargs)
        except Exception as e:
            raise _env_kwargs_error(task, env_kwargs, e, "") from e
        return SnapshotWrapper(env)

    return make


def _env_kwargs_error(task: str, env_kwargs: dict[str, Any], e: Exception, when: str) -> Exception:
    """The ConfigError for a task that fails with the user's ``env_kwargs`` (the task's own message, which says
    what is wrong); ``e`` itself when there are none (a bug of the task, not a user mistake)."""
    if not env_kwargs and not isinstance(e, TypeError):
        return e
    kind = "" if isinstance(e, TypeError | ValueError) else f"{type(e).__name__}: "
    return ConfigError(f"bad --env-kwargs for {task}{when}: {kind}{e}")


def probe_env(env: gym.Env, task: str, env_kwargs: dict[str, Any]) -> None:
    """One reset and one step of a throwaway ``env`` (its own RNG: the run's envs are not touched), so that
    kwargs a task accepts but cannot run with (a stock env takes any value and fails in its first step) are
    one clear error before the run directory exists, not a traceback or a NaN reward after it."""
    space = env.action_space
    try:
        obs, _ = env.reset(seed=0)
        if isinstance(space, gym.spaces.Box):
            action = np.clip(np.zeros(space.shape), space.low, space.high).astype(space.dtype)
            obs, reward, *_ = env.step(action)
            finite = np.isfinite(reward) and all(np.isfinite(np.asarray(v, dtype=float)).all()
                                                 for v in (obs.values() if isinstance(obs, dict) else [obs]))
            if not finite:
                raise ValueError("the first step's observation or reward is not finite")
    except Exception as e:
        raise _env_kwargs_error(task, env_kwargs, e, " (its first reset and step)") from e


def skill_key(envs: VectorEnv) -> str | None:
    """The info entry that measures the task's skill at an episode's last step (a hatrl task's ``skill_key``:
    the ant's ``goals_reached``, the planar tasks' ``obstacles_passed``), or None for a task that names none."""
    if isinstance(envs, SyncVectorEnv):
        key = getattr(envs.envs[0].unwrapped, "skill_key", None)
    else:  # an AsyncVectorEnv's envs live in its workers (asking one for a missing attribute breaks it)
        key = getattr(envs, "hatrl_skill_key", None)
    return key if isinstance(key, str) else None


def final_skills(info: dict[str, Any], key: str | None) -> dict[int, float]:
    """``{env index: the skill at its episode's last step}`` for the envs whose episode ended at this step, from a
    SAME_STEP vector env's info (``final_info``; every vector env of :func:`make_vector_env` provides ``key``)."""
    final = info.get("final_info") if key is not None else None
    if not final or key not in final:
        return {}
    values, mask = final[key], final.get("_" + key)
    return {int(i): float(values[i]) for i in (np.flatnonzero(mask) if mask is not None else range(len(values)))}


class FinalObsSyncVectorEnv(SyncVectorEnv):
    """Gymnasium's SyncVectorEnv with SAME_STEP autoreset whose ``step`` gathers only ``final_obs`` into its info
    (and, under ``final_info``, the task's :func:`skill_key` entry: what training logs of an ended episode).

    The training loop reads nothing else from the vector info, and merging every env's info dict into arrays
    (``_add_info``, per key and step) costs ~20 us per step on Ant-v5 (~9 keys), ~3% of an env step of PPO
    there. Otherwise the same: the same envs, resets, observations, rewards and flags (tested against
    SyncVectorEnv); ``hatrl evaluate`` and rollouts, which read the task's info, use the full SyncVectorEnv."""

    INTERNALS = ("_rewards", "_terminations", "_truncations", "_env_obs", "_observations", "_autoreset_envs",
                 "_add_info")
    """The SyncVectorEnv internals (Gymnasium 1.1-1.4) that :meth:`step` writes: where a Gymnasium lacks one,
    :func:`make_vector_env` uses the plain SyncVectorEnv instead (slower, the same results)."""

    def __init__(self, env_fns: Any, **kwargs: Any) -> None:
        super().__init__(env_fns, **kwargs)
        if self.autoreset_mode != AutoresetMode.SAME_STEP:
            raise ValueError(f"FinalObsSyncVectorEnv implements SAME_STEP autoreset only, got {self.autoreset_mode}")
        missing = [a for a in self.INTERNALS if not hasattr(self, a)]
        if missing:
            raise NotImplementedError(f"this Gymnasium's SyncVectorEnv has no {missing}")
        self._skill_key = skill_key(self)
        space = self.single_observation_space
        self._one_box_env = self.num_envs == 1 and isinstance(self._observations, dict | np.ndarray) and (
            isinstance(space, gym.spaces.Box) or (isinstance(space, gym.spaces.Dict)
                                                  and all(isinstance(v, gym.spaces.Box) for v in space.values())))

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if self._one_box_env:
            return self._step_one(actions)
        infos: dict[str, Any] = {}
        for i, action in enumerate(iterate(self.action_space, actions)):
            env = self.envs[i]
            obs, self._rewards[i], self._terminations[i], self._truncations[i], info = env.step(action)
            if self._terminations[i] or self._truncations[i]:
                infos = self._add_info(infos, self._final(obs, info), i)
                obs, _ = env.reset()
            self._env_obs[i] = obs
        self._observations = concatenate(self.single_observation_space, self._env_obs, self._observations)
        self._autoreset_envs = np.logical_or(self._terminations, self._truncations)
        return (copy.deepcopy(self._observations) if self.copy else self._observations, np.copy(self._rewards),
                np.copy(self._terminations), np.copy(self._truncations), infos)

    def _final(self, obs: Any, info: dict[str, Any]) -> dict[str, Any]:
        key = self._skill_key
        return {"final_obs": obs, "final_info": {key: info[key]}} if key is not None and key in info else \
            {"final_obs": obs}

    def _step_one(self, actions: np.ndarray) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """:meth:`step` of one env whose observations are a Box or a Dict of Boxes: the same, its observation
        written into the batch's arrays directly (Gymnasium's generic ``iterate`` and ``concatenate`` cost ~20 us
        per step at batch 1)."""
        infos: dict[str, Any] = {}
        env = self.envs[0]
        obs, self._rewards[0], self._terminations[0], self._truncations[0], info = env.step(actions[0])
        if self._terminations[0] or self._truncations[0]:
            infos = self._add_info(infos, self._final(obs, info), 0)
            obs, _ = env.reset()
        self._env_obs[0] = obs
        out = self._observations
        if isinstance(out, dict):
            for k, v in out.items():
                v[0] = obs[k]
        else:
            out[0] = obs
        self._autoreset_envs = np.logical_or(self._terminations, self._truncations)
        return (copy.deepcopy(out) if self.copy else out, np.copy(self._rewards), np.copy(self._terminations),
                np.copy(self._truncations), infos)


def make_vector_env(task: str, n_envs: int, vector: str = "sync",
                    env_kwargs: dict[str, Any] | None = None, full_info: bool = True) -> VectorEnv:
    """``n_envs`` copies of ``task`` in a Sync or Async vector env with SAME_STEP autoreset. ``full_info`` False
    (training): the sync env's info holds only ``final_obs`` (:class:`FinalObsSyncVectorEnv`)."""
    check_task(task)
    check_env_kwargs(task, dict(env_kwargs or {}))
    fns = [env_factory(task, dict(env_kwargs or {})) for _ in range(n_envs)]
    probe = fns[0]()  # fail fast, in this process, on bad kwargs
    try:
        probe_env(probe, task, dict(env_kwargs or {}))
        key = getattr(probe.unwrapped, "skill_key", None)
    finally:
        probe.close()
    cls = AsyncVectorEnv if vector == "async" else (SyncVectorEnv if full_info else FinalObsSyncVectorEnv)
    # copy=False: the engine copies every observation into its buffers (normalization makes new arrays) anyway.
    try:
        envs = cls(fns, autoreset_mode=AutoresetMode.SAME_STEP, copy=False)
    except NotImplementedError:  # FinalObsSyncVectorEnv on a Gymnasium without its internals
        envs = SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP, copy=False)
    envs.hatrl_skill_key = key  # (read by skill_key() for an AsyncVectorEnv)
    if not isinstance(envs.single_action_space, gym.spaces.Box):
        envs.close()
        raise ConfigError(f"{task} has action space {envs.single_action_space}; hatrl methods need a Box "
                          "(continuous) action space")
    return envs


def snapshot_envs(envs: VectorEnv) -> list[dict[str, Any]]:
    return list(envs.call("hatrl_snapshot"))


def restore_envs(envs: VectorEnv, snaps: list[dict[str, Any]]) -> None:
    envs.set_attr("hatrl_pending_state", list(snaps))
    envs.call("hatrl_restore")


def obs_shapes(space: gym.Space) -> dict[str, tuple[int, ...]] | tuple[int, ...]:
    if isinstance(space, gym.spaces.Dict):
        return {k: tuple(s.shape) for k, s in space.spaces.items()}
    return tuple(space.shape)
