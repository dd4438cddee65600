"""The one PPO + GAE engine. Every method (Scratch, Finetune, MCP, HAT, MLSH, ...) is this loop over a different
:class:`~hatrl.policies.base.Policy` and a different :class:`~hatrl.algos.schedules.Schedule` of trainable
parameter groups.

One update = one rollout of ``n_steps`` steps in each of ``n_envs`` envs, then ``n_epochs`` passes of
minibatch gradient steps on the PPO loss plus the policy's auxiliary loss, over the groups the schedule names.
A group that does not train in an update has ``requires_grad=False`` for that update, so it gets no gradient,
and Adam (which skips parameters whose ``.grad`` is None) moves neither it nor its moments: it is bit-identical.

The engine runs the policy either plainly (:meth:`Policy.act` under ``no_grad``, autograd) or through its numpy
kernels (:mod:`hatrl.kernels`, chosen by ``PPOConfig.kernels``): rollout inference and, where the kernels have it,
the closed-form gradient of a minibatch (into one gradient buffer whose frozen groups' stretches are never
attached as ``.grad``, so the same holds).
"""

from __future__ import annotations

import math
import random
import time
from collections import deque
from typing import Any

import numpy as np
import torch
from gymnasium.vector import VectorEnv
from torch import Tensor

from hatrl.algos.batch import RolloutBatch, all_finite, minibatches, rollout_buffer, stack_obs, to_torch
from hatrl.algos.gae import compute_gae
from hatrl.algos.losses import explained_variance, ppo_loss
from hatrl.algos.schedules import Schedule
from hatrl.config import PPOConfig
from hatrl.errors import CheckpointError, ConfigError, NonFiniteError
from hatrl.kernels import PolicyKernels, kernels_for
from hatrl.kernels.losses import ppo_loss_grads
from hatrl.kernels.optim import adam_step, clip_grad_norm, clip_grad_norm_numpy, fast_adam_ok, gradient_buffer
from hatrl.normalization import ObsNormalizer, RewardScaler
from hatrl.policies.base import Policy, PolicyStep
from hatrl.vec import final_skills, obs_shapes, restore_envs, skill_key, snapshot_envs


def _mean(values: list[Any]) -> float:
    """Mean of a metric's per-minibatch values: floats (numpy gradients) or 0-d tensors (autograd)."""
    if isinstance(values[0], Tensor):
        return float(torch.stack(values).mean())
    return float(np.mean(values))


def obs_normalizer(ppo: PPOConfig, observation_space: Any) -> ObsNormalizer:
    """The observation normalizer ``ppo`` describes (``norm_obs``, ``norm_obs_keys``, ``clip_obs``) for
    ``observation_space``, with fresh statistics; keys the space lacks raise a :class:`ConfigError`."""
    try:
        return ObsNormalizer(obs_shapes(observation_space), clip=ppo.clip_obs, enabled=ppo.norm_obs,
                             keys=ppo.obs_norm_keys())
    except ValueError as e:
        raise ConfigError(f"--norm-obs-keys {ppo.norm_obs_keys!r}: {e}; give some of those, or all") from e


class PPO:
    """The engine. Construct, call :meth:`reset` (or :meth:`load_state_dict`), then :meth:`iterate` per update.

    Args:
        p: the PPO settings (a run's ``TrainConfig.ppo``).
        policy: any :class:`Policy`.
        envs: a Gymnasium vector env with SAME_STEP autoreset (see :func:`hatrl.vec.make_vector_env`); one update
            is ``p.n_steps`` steps of each of its envs.
        schedule: which parameter groups train in each update.
        num_updates: the run's updates (``TrainConfig.num_updates``), over which ``p.anneal_lr`` anneals.

    The fast path is ``p.kernels`` (:mod:`hatrl.kernels`); :meth:`use_kernels` changes it.
    """

    def __init__(self, p: PPOConfig, policy: Policy, envs: VectorEnv, schedule: Schedule, *,
                 num_updates: int) -> None:
        self.p, self.num_updates = p, num_updates
        self.policy, self.envs, self.schedule = policy, envs, schedule
        self.kernels: PolicyKernels | None = None
        self.use_kernels(self.p.kernels)
        self.n_envs = envs.num_envs
        self.groups = policy.parameter_groups()
        self._check_groups()
        # One Adam over every parameter: the schedule freezes groups by withholding their gradients (Adam skips a
        # parameter whose .grad is None). A single param group is one fused kernel per step; fused: ~20% faster.
        # --group-lr: one Adam param group per learning rate (the policy's groups not named share --lr).
        unknown = sorted(set(self.p.group_lr) - set(self.groups))
        if unknown:
            raise ConfigError(f"--group-lr names {unknown}, which this policy lacks; its parameter groups are "
                              f"{sorted(self.groups)}")
        by_lr: dict[float, list[torch.nn.Parameter]] = {}
        for name, ps in self.groups.items():
            by_lr.setdefault(float(self.p.group_lr.get(name, self.p.lr)), []).extend(ps)
        params: Any = [{"params": ps, "lr": lr} for lr, ps in by_lr.items()] if len(by_lr) > 1 \
            else [q for ps in self.groups.values() for q in ps]
        try:
            self.optimizer = torch.optim.Adam(params, lr=self.p.lr, eps=self.p.adam_eps, fused=True)
        except RuntimeError:  # a torch without the fused CPU kernel: the same update, foreach-implemented
            self.optimizer = torch.optim.Adam(params, lr=self.p.lr, eps=self.p.adam_eps)
        self._base_lrs = [pg["lr"] for pg in self.optimizer.param_groups]
        self.obs_norm = obs_normalizer(self.p, envs.single_observation_space)
        self.rew_scaler = RewardScaler(self.n_envs, self.p.gamma, clip=self.p.clip_reward,
                                       enabled=self.p.norm_reward)
        space = envs.single_action_space
        self.act_low, self.act_high = space.low.astype(np.float32), space.high.astype(np.float32)
        self.steps_per_update = self.p.n_epochs * math.ceil(self.p.n_steps * self.n_envs / self.p.minibatch_size)
        """Minibatch gradient steps of a whole update (fewer where ``target_kl`` stops it early)."""
        self.update_idx = 0
        self.env_steps = 0
        self.episodes = 0
        self.recent_returns: deque[float] = deque(maxlen=10)
        self.recent_lengths: deque[int] = deque(maxlen=10)
        self.skill_key = skill_key(envs)
        """The task's skill measure at an episode's end (its info entry, e.g. the ant's ``goals_reached``), whose
        mean over the last 10 episodes each progress row logs as ``episode_skill_mean``; None: no such column."""
        self.recent_skills: deque[float] = deque(maxlen=10)
        self._ep_return = np.zeros(self.n_envs, np.float64)
        self._ep_length = np.zeros(self.n_envs, np.int64)
        self.obs: Any = None  # normalized current observation, [N, ...]
        self.state: dict[str, Tensor] = {}

    def use_kernels(self, mode: str) -> None:
        """Run the policy through its :mod:`hatrl.kernels` of ``mode`` (``"numpy"``, ``"numpy-flat"`` or
        ``"torch"``: :data:`hatrl.kernels.KERNELS`) from now on."""
        self.kernels = kernels_for(self.policy, mode)
        self.kernels_mode = mode

    def _act(self, obs: Any) -> PolicyStep:
        if self.kernels is not None:
            return self.kernels.act(obs, self.state)
        return self.policy.act(to_torch(obs), self.state)

    def _value(self, obs: Any, state: dict[str, Tensor]) -> np.ndarray:
        if self.kernels is not None:
            return self.kernels.value(obs, state)
        return self.policy.value(to_torch(obs), state).numpy()

    def _check_groups(self) -> None:
        seen: dict[int, str] = {}
        for name, ps in self.groups.items():
            for p in ps:
                if id(p) in seen:
                    raise ValueError(f"parameter in both groups {seen[id(p)]!r} and {name!r}")
                seen[id(p)] = name
        missing = [n for n, p in self.policy.named_parameters() if id(p) not in seen]
        if missing:
            raise ValueError(f"parameters in no group: {missing[:5]} (parameter_groups must cover all)")

    # ------------------------------------------------------------------ rollout

    def reset(self, seed: int) -> None:
        """Seed everything and start the first episodes."""
        random.seed(seed)
        np.random.seed(seed)
        torch.manual_seed(seed)
        self.envs.action_space.seed(seed)
        raw, _ = self.envs.reset(seed=seed)
        self.obs_norm.update(raw, self.frozen_obs_keys())
        self.obs = self.obs_norm.normalize(raw)
        self.state = self.policy.initial_state(self.n_envs)

    def frozen_obs_keys(self) -> frozenset[str]:
        """The observation keys whose normalization statistics stay fixed in this update: those read by a group
        the schedule freezes in it (:meth:`~hatrl.policies.base.Policy.group_inputs`), so a frozen group's
        action distribution stays the same function of the raw state. ``""`` is a Box space's one key. None
        with ``freeze_obs_norm`` off."""
        if not self.p.freeze_obs_norm:
            return frozenset()
        # A schedule that alternates inside the update: the keys frozen in every one of its phases (for HAT's the
        # state, read by the primitives; the goal adapts, read by the gating alone, as in its gating updates).
        frozen: set[str] | None = None
        for trainable in self.schedule.update_phases(self.update_idx, self.steps_per_update, list(self.groups)):
            keys: set[str] = set()
            for group, reads in self.policy.group_inputs().items():
                if group not in trainable:
                    keys |= set(self.obs_norm.stats) if reads is None or not self.obs_norm.is_dict else set(reads)
            frozen = keys if frozen is None else frozen & keys
        return frozenset(frozen or ())

    @torch.no_grad()
    def collect(self) -> RolloutBatch:
        """One rollout of ``n_steps`` steps of the ``n_envs`` envs, with its advantages, flattened."""
        T, N = self.p.n_steps, self.n_envs
        obs_buf: Any = ({k: np.zeros((T, N, *v.shape[1:]), np.float32) for k, v in self.obs.items()}
                        if isinstance(self.obs, dict) else np.zeros((T, N, *self.obs.shape[1:]), np.float32))
        actions = np.zeros((T, N, self.act_low.shape[0]), np.float32)
        log_probs = np.zeros((T, N), np.float32)
        values = np.zeros((T, N), np.float32)
        next_values = np.zeros((T, N), np.float32)
        rewards = np.zeros((T, N), np.float32)
        terminated = np.zeros((T, N), bool)
        episode_end = np.zeros((T, N), bool)
        frozen = self.frozen_obs_keys()
        extras: dict[str, Tensor] = {}
        states: dict[str, Tensor] = {}
        # numpy views of those torch buffers, written at every step (a torch __setitem__ costs a few us more)
        views: dict[tuple[str, str], np.ndarray] = {}
        policy = self.policy
        for t in range(T):
            if isinstance(obs_buf, dict):
                for k in obs_buf:
                    obs_buf[k][t] = self.obs[k]
            else:
                obs_buf[t] = self.obs
            for k, v in self.state.items():  # the state the action was taken in (evaluate needs it)
                view = views.get(("state", k))
                if view is None:
                    view = views["state", k] = rollout_buffer(states, k, T, v).numpy()
                view[t] = v.numpy()
            step = self._act(self.obs)
            for k, v in step.extras.items():
                view = views.get(("extra", k))
                if view is None:
                    view = views["extra", k] = rollout_buffer(extras, k, T, v).numpy()
                view[t] = v.numpy()
            a = step.actions.numpy()
            actions[t], log_probs[t], values[t] = a, step.log_prob.numpy(), step.value.numpy()
            # np.minimum(np.maximum(...)): np.clip's result, without its Python wrapper (~3 us at batch 1)
            raw_obs, r, term, trunc, info = self.envs.step(np.minimum(np.maximum(a, self.act_low), self.act_high))
            if not (all_finite(raw_obs) and np.isfinite(r).all()):
                raise NonFiniteError(f"the environment returned a non-finite observation or reward at env step "
                                     f"{self.env_steps + (t + 1) * N}; check the task or its --env-kwargs")
            end = term | trunc
            self._track_episodes(r, end, info)
            rewards[t] = self.rew_scaler(r, end)
            terminated[t], episode_end[t] = term, end
            self.obs_norm.update(raw_obs, frozen)
            self.obs = self.obs_norm.normalize(raw_obs)
            state_next = step.state
            # Bootstrap truncated episodes from their true final observation (SAME_STEP autoreset).
            if trunc.any() and (trunc_only := trunc & ~term).any():
                idx = np.flatnonzero(trunc_only)
                final = self.obs_norm.normalize(stack_obs([info["final_obs"][i] for i in idx]))
                sub_state = {k: v[torch.from_numpy(idx)] for k, v in state_next.items()}
                next_values[t, idx] = self._value(final, sub_state)
            self.state = policy.reset_state(state_next, torch.from_numpy(end)) if state_next else state_next
        last_value = self._value(self.obs, self.state)
        # V(s_{t+1}) for every step that did not end an episode (ended steps keep their final-obs value or 0).
        following = np.concatenate([values[1:], last_value[None]], axis=0)
        next_values = np.where(episode_end, next_values, following)
        adv, returns = compute_gae(rewards, values, next_values, terminated, episode_end,
                                   self.p.gamma, self.p.gae_lambda)
        self.env_steps += T * N
        roll = {"obs": obs_buf, "actions": actions, "log_probs": log_probs, "values": values,
                "next_values": next_values, "rewards": rewards, "terminated": terminated, "episode_end": episode_end,
                "advantages": adv, "returns": returns, "extras": extras, "states": states}
        # Hierarchical methods add their own advantage streams (macro steps, terminations) or replace these.
        self.policy.postprocess_rollout(roll, self.p.gamma, self.p.gae_lambda)
        flat = lambda x: torch.from_numpy(np.ascontiguousarray(x).reshape(T * N, *x.shape[2:]))  # noqa: E731
        return RolloutBatch(
            obs=({k: flat(v) for k, v in obs_buf.items()} if isinstance(obs_buf, dict) else flat(obs_buf)),
            actions=flat(actions), log_probs=flat(log_probs), values=flat(values),
            advantages=flat(roll["advantages"]), returns=flat(roll["returns"]),
            extras={k: v.reshape(T * N, *v.shape[2:]) for k, v in roll["extras"].items()},
            states={k: v.reshape(T * N, *v.shape[2:]) for k, v in states.items()}, extras_tn=roll["extras"])

    def _track_episodes(self, r: np.ndarray, end: np.ndarray, info: dict[str, Any]) -> None:
        self._ep_return += r
        self._ep_length += 1
        if not end.any():
            return
        self.recent_skills.extend(final_skills(info, self.skill_key).values())  # (in env order, as the returns)
        for i in np.flatnonzero(end):
            self.recent_returns.append(float(self._ep_return[i]))
            self.recent_lengths.append(int(self._ep_length[i]))
            self.episodes += 1
        self._ep_return[end] = 0.0
        self._ep_length[end] = 0

    # ------------------------------------------------------------------ update

    def update(self, batch: RolloutBatch) -> dict[str, float]:
        """``n_epochs`` of minibatch PPO steps on ``batch`` over the groups the schedule trains now.

        Each minibatch's gradient comes from the policy's closed-form kernels where the engine has them
        (:attr:`kernels`, ``has_grads``) and from autograd otherwise; both compute the same function (to float32
        rounding), draw the same shuffles, and clip and step the same way."""
        p = self.p
        kern = self.kernels if self.kernels is not None and self.kernels.has_grads else None
        everything = list(self.groups)
        trainable: list[str] = []

        def select(step: int) -> None:  # the groups of this minibatch step (the update's, unless it alternates)
            nonlocal trainable, train_params, grads_np, segments
            chosen = self.schedule.trainable_step(self.update_idx, step, self.steps_per_update, everything)
            if trainable and set(trainable) == chosen:
                return
            trainable = [g for g in self.groups if g in chosen]  # the policy's group order (see _trainable_groups)
            if not trainable:
                raise ValueError(f"schedule trains no group at update {self.update_idx}, step {step}")
            train_params = [q for g in trainable for q in self.groups[g]]
            self._freeze_all_but(trainable)
            if kern is not None:
                grads_np, segments = gradient_buffer(self.groups, trainable)

        train_params: list[torch.nn.Parameter] = []
        grads_np: Any = None
        segments: list[np.ndarray] = []
        self._trainable_groups()  # the schedule trains some group in this update, or a clear error
        select(0)
        step = 0
        lr_now = self._anneal_lr()
        fast_adam = fast_adam_ok(self.optimizer)
        loss_kw = dict(clip_coef=p.clip_coef, clip_vloss=p.clip_vloss, vf_coef=p.vf_coef, ent_coef=p.ent_coef,
                       norm_adv=p.norm_adv)
        n_mb = math.ceil(batch.size / p.minibatch_size)
        sums: dict[str, list[Any]] = {}
        grad_norms: list[float] = []
        stopped_early = False
        try:
            for _epoch in range(p.n_epochs):
                for obs, mb, mb_extras in minibatches(batch, p.minibatch_size, as_numpy=kern is not None):
                    select(step)
                    step += 1
                    if kern is not None:
                        total, metrics = kern.loss_grads(
                            obs, mb["actions"], mb_extras,
                            lambda lp, ent, v, d=mb: ppo_loss_grads(
                                lp, d["log_probs"], d["advantages"], v, d["values"], d["returns"], ent, **loss_kw),
                            grads_np, trainable)
                    else:
                        total, metrics = self._grads_autograd(obs, mb, mb_extras, train_params, loss_kw)
                    if not math.isfinite(total):
                        bad = [k for k, v in metrics.items() if not math.isfinite(float(v))]
                        raise NonFiniteError(f"non-finite loss at update {self.update_idx + 1} "
                                             f"(non-finite terms: {', '.join(bad) or 'total'})")
                    grad_norms.append(clip_grad_norm_numpy(segments, p.max_grad_norm) if kern is not None
                                      else clip_grad_norm(train_params, p.max_grad_norm))
                    adam_step(self.optimizer, train_params, fast_adam)
                    for k, v in metrics.items():
                        sums.setdefault(k, []).append(v)
                if p.target_kl is not None and _mean(sums["train/approx_kl"][-n_mb:]) > p.target_kl:
                    stopped_early = True
                    break
        finally:
            for ps in self.groups.values():
                for q in ps:
                    q.requires_grad_(True)
        self._check_finite(self._trainable_groups())
        out = {k: _mean(v) for k, v in sums.items()}
        out["train/grad_norm"] = float(np.mean(grad_norms))
        out["train/lr"] = lr_now
        out["train/explained_variance"] = explained_variance(batch.values, batch.returns)
        out["train/stopped_early"] = float(stopped_early)
        return out

    def _trainable_groups(self) -> list[str]:
        """The groups the schedule trains in this update, in the policy's group order (a set of strings iterates
        in an order that changes with the process's hash seed, and the parameters' order changes the float sum
        of the gradient norm: runs of one seed would differ from process to process)."""
        chosen = self.schedule.trainable(self.update_idx, list(self.groups))
        trainable = [g for g in self.groups if g in chosen]
        if not trainable:
            raise ValueError(f"schedule trains no group at update {self.update_idx}")
        return trainable

    def _freeze_all_but(self, trainable: list[str]) -> None:
        for g, ps in self.groups.items():
            for q in ps:
                q.requires_grad_(g in trainable)
                q.grad = None  # a frozen group keeps no stale gradient from an earlier phase for Adam to apply

    def _anneal_lr(self) -> float:
        """The learning rate of this update (set into the optimizer when annealed)."""
        if self.p.anneal_lr:
            frac = 1.0 - self.update_idx / max(self.num_updates, 1)
            for pg, base in zip(self.optimizer.param_groups, self._base_lrs, strict=True):
                pg["lr"] = base * frac
            return self.p.lr * frac
        return self.p.lr

    def _check_finite(self, trainable: list[str]) -> None:
        for g in trainable:
            for q in self.groups[g]:
                if not torch.isfinite(q).all():
                    name = next(n for n, x in self.policy.named_parameters() if x is q)
                    raise NonFiniteError(f"parameter {name} (group {g!r}) became non-finite at update "
                                         f"{self.update_idx + 1}; lower --lr or --max-grad-norm")

    def _grads_autograd(self, obs: Any, mb: dict[str, Tensor], mb_extras: dict[str, Tensor],
                        train_params: list[torch.nn.Parameter], loss_kw: dict[str, Any]
                        ) -> tuple[float, dict[str, Tensor]]:
        """A minibatch's PPO loss plus the policy's auxiliary loss, backpropagated by autograd into the training
        parameters' ``.grad`` (set anew: the frozen ones have none); returns the loss and the metrics."""
        ev = self.policy.evaluate(obs, mb["actions"], mb_extras)
        loss, metrics = ppo_loss(ev.log_prob, mb["log_probs"], mb["advantages"], ev.value, mb["values"],
                                 mb["returns"], ev.entropy, **loss_kw)
        aux, aux_metrics = self.policy.auxiliary_loss(obs, ev)
        total = loss + aux
        for q in train_params:  # zero_grad(set_to_none=True) on what trains
            q.grad = None
        total.backward()
        return float(total.detach()), {**metrics, **aux_metrics}

    def reset_group(self, name: str) -> None:
        """Re-initialize group ``name`` (the policy's :meth:`~Policy.reset_group`) and forget its Adam state."""
        if name not in self.groups:
            raise ValueError(f"cannot reset group {name!r}: the policy has {sorted(self.groups)}")
        self.policy.reset_group(name)
        for q in self.groups[name]:
            self.optimizer.state.pop(q, None)

    def iterate(self) -> dict[str, Any]:
        """One update (rollout + optimization). Returns the progress row for it."""
        t0 = time.perf_counter()
        # Resets come before the rollout, so the update's data is collected by the parameters it trains.
        for g in sorted(self.schedule.reset_groups(self.update_idx)):
            self.reset_group(g)
        batch = self.collect()
        t1 = time.perf_counter()
        metrics = self.update(batch)
        t2 = time.perf_counter()
        phase = self.schedule.phase(self.update_idx)
        self.update_idx += 1
        row: dict[str, Any] = {
            "update": self.update_idx, "env_steps": self.env_steps, "episodes": self.episodes,
            "rollout/episode_return_mean": float(np.mean(self.recent_returns)) if self.recent_returns else math.nan,
            "rollout/episode_length_mean": float(np.mean(self.recent_lengths)) if self.recent_lengths else math.nan,
            **({"rollout/episode_skill_mean": float(np.mean(self.recent_skills)) if self.recent_skills else math.nan}
               if self.skill_key is not None else {}),
            **metrics,
            "train/phase": phase,
            "time/sps": batch.size / (t2 - t0),
            "time/rollout_s": t1 - t0, "time/update_s": t2 - t1,
        }
        row.update(self.policy.rollout_diagnostics(batch.extras_tn))
        return row

    # ------------------------------------------------------------------ state

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue bit-exactly: parameters, Adam, normalizers, RNGs, envs, counters."""
        return {
            "policy": self.policy.state_dict(), "optimizer": self.optimizer.state_dict(),
            "obs_norm": self.obs_norm.state_dict(), "rew_scaler": self.rew_scaler.state_dict(),
            "rng": {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()},
            "envs": snapshot_envs(self.envs),
            "counters": {"update_idx": self.update_idx, "env_steps": self.env_steps, "episodes": self.episodes},
            "episode_stats": {"recent_returns": list(self.recent_returns),
                              "recent_lengths": list(self.recent_lengths), "recent_skills": list(self.recent_skills),
                              "ep_return": self._ep_return.copy(), "ep_length": self._ep_length.copy()},
            "obs": self.obs, "state": self.state,
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        try:
            self.policy.load_state_dict(d["policy"])
            self.optimizer.load_state_dict(d["optimizer"])
        except (KeyError, RuntimeError, ValueError) as e:
            raise CheckpointError(f"the checkpoint does not fit this run's policy or optimizer ({e}); it was "
                                  "written by another hatrl version or for other --policy-kwargs") from e
        self.obs_norm.load_state_dict(d["obs_norm"])
        self.rew_scaler.load_state_dict(d["rew_scaler"])
        random.setstate(d["rng"]["python"])
        np.random.set_state(d["rng"]["numpy"])
        torch.set_rng_state(d["rng"]["torch"])
        self.envs.reset(seed=0)  # a reset is required before stepping; the snapshot then overwrites all state
        restore_envs(self.envs, d["envs"])
        c = d["counters"]
        self.update_idx, self.env_steps, self.episodes = c["update_idx"], c["env_steps"], c["episodes"]
        es = d["episode_stats"]
        self.recent_returns.clear()
        self.recent_returns.extend(es["recent_returns"])
        self.recent_lengths.clear()
        self.recent_lengths.extend(es["recent_lengths"])
        self.recent_skills.clear()
        self.recent_skills.extend(es.get("recent_skills", ()))  # (a checkpoint written before they were logged)
        self._ep_return, self._ep_length = es["ep_return"].copy(), es["ep_length"].copy()
        self.obs, self.state = d["obs"], d["state"]

