"""MLSH: a master policy that picks one of k sub-policies every N steps, trained through the one PPO engine.

Frans, Ho, Chen, Abbeel & Schulman, "Meta Learning Shared Hierarchies", ICLR 2018
(https://arxiv.org/abs/1710.09767); reference code: openai/mlsh (archived, TF1 + MPI). Which parameters train
when (warmup, joint training, master resets, transfer) is the schedule's business:
:mod:`hatrl.methods.mlsh`.

Execution, per env: ``state["counter"]`` counts the steps since the episode started (the engine's
``reset_state`` zeroes it at every episode start). At a step with ``counter % N == 0`` the master samples
``k_t ~ pi_M(. | s, g)``; in between ``k_t = k_{t-1}`` (``state["sub"]``). The action is
``a_t ~ N(mu_{k_t}(s), sigma_{k_t}^2)`` with the sub-policy on the state only (``obs["state"]`` of a Dict
space; the whole observation of a Box space). So the master acts exactly every N steps and at every episode
start, as MLSH's rollout generator does (``t % macrolen == 0``), except that an episode end here cuts the
macro step short instead of waiting for the period to finish.

Learning:

* **sub-policies**: the engine's PPO loss on ``log pi_{k_t}(a_t | s_t)``. Their advantages must be consistent
  across sub-policy switches (openai/mlsh issue #7: its GAE chains one sub-policy's value estimate into
  another's at a switch). Here a *single* critic ``V(s, g, onehot(k), c/N)`` evaluates the hierarchical
  agent's full Markov state: the observation, the running sub-policy and the phase ``c`` within the macro
  step. With the master fixed, ``(s, g, k, c)`` is a Markov chain, so GAE with this one critic along the
  executed trajectory is the ordinary, consistent GAE of that chain; a switch is just a transition whose next
  value ``V(s', g', onehot(k'), 0)`` is that of the sub-policy the master actually chose (an unbiased sample
  of the value before the choice). Nothing is cut or re-bootstrapped at a switch, so the advantage of every
  sub-policy action credits the whole future return, i.e. the sub-policies optimize the hierarchy's return,
  not their own segment's. The bootstrap value where the master is about to choose (truncation or rollout
  end at a period boundary) is the expectation ``sum_k pi_M(k | s, g) V(s, g, onehot(k), 0)``.
* **master**: a clipped surrogate (+ value loss + entropy bonus) as an auxiliary loss, masked to the steps
  where it acted, on macro-step GAE advantages (:func:`~hatrl.algos.option_losses.macro_gae`: reward = the
  plain sum over the period, as MLSH; ``macro_gamma`` per macro step) from its own critic ``V_M(s, g)``,
  computed in :meth:`MLSHPolicy.postprocess_rollout` and normalized over the rollout's decisions (MLSH
  normalizes the master's advantages per rollout too). The master critic is part of the master: it is reset
  with it, as MLSH re-creates the master's value function with its policy.

Truncation approximation: the engine shows the policy an episode's true final observation only through
:meth:`value` (the low-level bootstrap), so the master's bootstrap after a truncated macro step is ``V_M`` of
the last observation the master critic saw (one env step before the final one). With 1000-step time limits
and N = 10 a truncation always coincides with a period boundary and the error is one step of a smooth value
function.

Deterministic evaluation: the master's argmax and the sub-policy's mean.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from hatrl.algos.option_losses import (
    categorical_entropy,
    macro_gae,
    masked_mean,
    masked_ppo_surrogate,
    masked_value_loss,
    normalize_masked,
)
from hatrl.policies.base import Obs, Policy, PolicyEval, PolicyStep
from hatrl.policies.gaussian import obs_dim_and_keys
from hatrl.policies.networks import BatchedMLP, diag_gaussian_entropy, diag_gaussian_log_prob, flat_obs, mlp
from hatrl.policies.option_critic import sample_categorical


class MLSHPolicy(Policy):
    """k Gaussian sub-policies on the state, a categorical master on (state, goal), a low-level critic on
    (state, goal, running sub-policy, phase) and a master critic on (state, goal).

    Networks are ``hidden`` (64x64) ``activation`` (tanh) MLPs like the flat baseline's (MLSH used 32x32; the
    same size as the other baselines keeps the comparison about the hierarchy, not capacity). The k sub-policy
    means are one :class:`~hatrl.policies.networks.BatchedMLP` (output gain 0.01), with state-independent
    log-stds ``[k, A]``; the master's logits start near uniform (gain ``master_init_gain``, 0.01).

    Parameter groups: ``subpolicies`` (means + log-stds), ``critic`` (the low-level critic), ``master`` (master
    policy + master critic, reset together).

    Args:
        observation_space: Box, or Dict with a ``"state"`` key (sub-policies read only that key).
        action_space: Box.
        n_subpolicies: k (4, as the other hierarchical baselines' option count).
        macro_duration: N, env steps per master decision (10). MLSH's README runs AntBandits with 1000, one
            decision per episode, because there the goal is fixed for the episode; our tasks need steering
            within an episode (a goal direction, terrain ahead). For the ant and cheetah tasks (dt = 0.05 s)
            10 steps are 0.5 s, about one gait cycle: long enough that a sub-policy is a skill (a gait, a
            heading) rather than a joint command, short enough for 100 decisions per 1000-step episode. (The
            walker's dt is 0.008 s; its 10 steps are 0.08 s, so a walker experiment may want a longer N.)
        master_entropy: entropy bonus of the master at its decisions (0.01, the usual categorical PPO value).
            MLSH instead forces a uniformly random sub-policy 10% of the time, which makes the stored
            log-probs off-policy; an entropy bonus keeps the master exploring and PPO's ratio exact.
        master_vf_coef: weight of the master critic's loss (0.5, the engine's default ``vf_coef``).
        master_clip: PPO clip range of the master (0.2, the engine's default).
        macro_gamma: discount per macro step; ``None`` (default) gives ``gamma ** N``, so that the master's
            horizon in env steps equals the flat methods' (MLSH uses 0.99 per macro step, i.e. a 10x longer
            horizon than its sub-policies').
        macro_lambda: GAE lambda of the master's macro steps; ``None`` (default) reuses the engine's
            ``gae_lambda``, as every run before this option did. MLSH uses 0.98 at the macro level; at the
            standard scale's low-level 0.8, ``lambda * macro_gamma`` = 0.65 per decision is a master credit of
            about three decisions (1.5 s), which a master that must steer toward goals 5 m away may lack.
        master_init_gain: gain of the master's last layer at its initialization (and at every reset). The
            default 0.01 starts it near uniform, as the flat policy's actor; a gain of ~1 starts it with
            choices that differ from state to state (and goal to goal), so that the sub-policies see different
            data from the first update: with near-uniform choices among k identical sub-policies (all start at
            the same near-zero output) no sub-policy's data differ from another's, and nothing breaks the tie.
        hidden, activation, log_std_init: network sizes, nonlinearity, initial log-std of the sub-policies.
    """

    def __init__(self, observation_space: gym.Space, action_space: gym.spaces.Box, *, n_subpolicies: int = 4,
                 macro_duration: int = 10, master_entropy: float = 0.01, master_vf_coef: float = 0.5,
                 master_clip: float = 0.2, macro_gamma: float | None = None, macro_lambda: float | None = None,
                 hidden: Sequence[int] = (64, 64), activation: str = "tanh", log_std_init: float = 0.0,
                 master_init_gain: float = 0.01) -> None:
        super().__init__()
        if not isinstance(action_space, gym.spaces.Box):
            raise TypeError(f"MLSHPolicy needs a Box action space, got {action_space}")
        if n_subpolicies < 1:
            raise ValueError(f"n_subpolicies must be >= 1, got {n_subpolicies}")
        if macro_duration < 1:
            raise ValueError(f"macro_duration must be >= 1 env step, got {macro_duration}")
        if master_entropy < 0 or master_vf_coef < 0 or master_clip <= 0:
            raise ValueError("master_entropy and master_vf_coef must be >= 0 and master_clip > 0")
        if macro_gamma is not None and not 0.0 <= macro_gamma <= 1.0:
            raise ValueError(f"macro_gamma must lie in [0, 1] (or be null), got {macro_gamma}")
        if macro_lambda is not None and not 0.0 <= macro_lambda <= 1.0:
            raise ValueError(f"macro_lambda must lie in [0, 1] (or be null), got {macro_lambda}")
        if not master_init_gain > 0:
            raise ValueError(f"master_init_gain must be > 0, got {master_init_gain}")
        in_dim, self.obs_keys = obs_dim_and_keys(observation_space)
        if isinstance(observation_space, gym.spaces.Dict):
            if "state" not in observation_space.spaces:
                raise ValueError(f"MLSH's sub-policies read obs['state']; the space has {list(observation_space)}")
            self.state_key: str | None = "state"
            state_dim = int(np.prod(observation_space["state"].shape))
        else:
            self.state_key, state_dim = None, in_dim
        act_dim = int(np.prod(action_space.shape))
        self.k, self.N = n_subpolicies, macro_duration
        self.master_entropy, self.master_vf_coef = float(master_entropy), float(master_vf_coef)
        self.master_clip, self.macro_gamma, self.macro_lambda = float(master_clip), macro_gamma, macro_lambda
        self.log_std_init = float(log_std_init)
        hidden = tuple(hidden)
        self.sub_means = BatchedMLP(n_subpolicies, state_dim, hidden, act_dim, activation, out_gain=0.01)
        self.sub_log_std = nn.Parameter(torch.full((n_subpolicies, act_dim), self.log_std_init))
        self.critic = mlp(in_dim + n_subpolicies + 1, hidden, 1, activation, out_gain=1.0)
        self.master = mlp(in_dim, hidden, n_subpolicies, activation, out_gain=float(master_init_gain))
        self.master_critic = mlp(in_dim, hidden, 1, activation, out_gain=1.0)

    # ------------------------------------------------------------------ networks

    def _inputs(self, obs: Obs) -> tuple[Tensor, Tensor]:
        """``(x, s)``: the whole observation ``[B, D]`` (master, critics) and the state ``[B, S]`` (sub-policies)."""
        x = flat_obs(obs, self.obs_keys)
        s = obs[self.state_key] if self.state_key is not None else x  # type: ignore[index]
        return x, s

    def _critic(self, x: Tensor, sub: Tensor, counter: Tensor) -> Tensor:
        phase = (counter % self.N).to(x.dtype) / self.N
        z = torch.cat([x, F.one_hot(sub, self.k).to(x.dtype), phase[:, None]], dim=-1)
        return self.critic(z).squeeze(-1)

    def _sub(self, s: Tensor, sub: Tensor) -> tuple[Tensor, Tensor]:
        return self.sub_means.forward_rows(s, sub), self.sub_log_std[sub]

    # ------------------------------------------------------------------ interface

    def initial_state(self, n: int) -> dict[str, Tensor]:
        return {"sub": torch.zeros(n, dtype=torch.long), "counter": torch.zeros(n, dtype=torch.long)}

    def act(self, obs: Obs, state: dict[str, Tensor], deterministic: bool = False) -> PolicyStep:
        x, s = self._inputs(obs)
        counter, sub = state["counter"], state["sub"]
        acts = counter % self.N == 0
        if acts.any():  # 9 steps in 10 no env needs the master's policy: skip it (a third of the step's cost)
            logits = self.master(x)
            log_pi = torch.log_softmax(logits, dim=-1)
            choice = logits.argmax(-1) if deterministic else sample_categorical(log_pi)
            sub = torch.where(acts, choice, sub)
            master_log_prob = torch.where(acts, log_pi.gather(1, sub[:, None]).squeeze(1), 0.0)
        else:
            master_log_prob = torch.zeros(x.shape[0])
        mean, log_std = self._sub(s, sub)
        actions = mean if deterministic else mean + torch.randn_like(mean) * log_std.exp()
        extras = {
            "sub": sub,
            "master_acted": acts,
            "master_log_prob": master_log_prob,  # where the master acted (0 elsewhere)
            "master_value": self.master_critic(x).squeeze(-1),  # every step: truncation bootstrap (see above)
        }
        return PolicyStep(actions, diag_gaussian_log_prob(actions, mean, log_std), self._critic(x, sub, counter),
                          extras, {"sub": sub, "counter": counter + 1})

    def value(self, obs: Obs, state: dict[str, Tensor]) -> Tensor:
        """The low-level critic for the state reached; where the master chooses next, its expectation over
        the master's choice."""
        x, _ = self._inputs(obs)
        counter, sub = state["counter"], state["sub"]
        v = self._critic(x, sub, counter)
        choose = counter % self.N == 0
        if choose.any():
            B = x.shape[0]
            probs = torch.softmax(self.master(x), dim=-1)  # [B, k]
            all_k = torch.arange(self.k).repeat(B)
            v_k = self._critic(x.repeat_interleave(self.k, 0), all_k, torch.zeros_like(all_k)).view(B, self.k)
            v = torch.where(choose, (probs * v_k).sum(-1), v)
        return v

    def evaluate(self, obs: Obs, actions: Tensor, extras: dict[str, Tensor]) -> PolicyEval:
        x, s = self._inputs(obs)
        sub = extras["sub"].long()
        counter = extras["state/counter"].long()
        mean, log_std = self._sub(s, sub)
        # The master's terms count only at its complete decisions (~1 row in 10): computed at those rows alone,
        # so the ``master_*`` extras are ``[D]`` for the minibatch's D decisions (their mask all set).
        sel = extras["master_mask"].nonzero().squeeze(1)
        x_m = x[sel]
        logits = self.master(x_m)
        ev_extras = {
            "master_log_prob": torch.log_softmax(logits, -1).gather(1, sub[sel, None]).squeeze(1),
            "master_log_prob_old": extras["master_log_prob"][sel], "master_entropy": categorical_entropy(logits),
            "master_value": self.master_critic(x_m).squeeze(-1),
            "master_advantage": extras["master_advantage"][sel], "master_return": extras["master_return"][sel],
            "master_mask": torch.ones(sel.shape[0], dtype=torch.bool),
        }
        return PolicyEval(diag_gaussian_log_prob(actions, mean, log_std), diag_gaussian_entropy(log_std),
                          self._critic(x, sub, counter), ev_extras)

    def auxiliary_loss(self, obs: Obs, ev: PolicyEval) -> tuple[Tensor, dict[str, Tensor]]:
        e = ev.extras
        mask = e["master_mask"]
        pg, m = masked_ppo_surrogate(e["master_log_prob"], e["master_log_prob_old"], e["master_advantage"], mask,
                                     clip_coef=self.master_clip)
        vf = masked_value_loss(e["master_value"], e["master_return"], mask)
        entropy = masked_mean(e["master_entropy"], mask)
        loss = pg + self.master_vf_coef * vf - self.master_entropy * entropy
        return loss, {"mlsh/master_policy_loss": pg.detach(), "mlsh/master_value_loss": vf.detach(),
                      "mlsh/master_entropy": entropy.detach(), "mlsh/master_approx_kl": m["approx_kl"],
                      "mlsh/master_clip_fraction": m["clip_fraction"]}

    def postprocess_rollout(self, roll: dict[str, Any], gamma: float, gae_lambda: float) -> None:
        """Add the master's macro-step ``master_advantage`` (normalized), ``master_return``, ``master_mask``
        (complete macro steps) and ``macro_reward`` ``[T, N]`` to the extras; see :func:`macro_gae`."""
        ex = roll["extras"]
        macro_gamma = gamma ** self.N if self.macro_gamma is None else self.macro_gamma
        out = macro_gae(roll["rewards"], ex["master_acted"].numpy(), roll["terminated"], roll["episode_end"],
                        ex["master_value"].numpy(), macro_gamma=macro_gamma,
                        gae_lambda=gae_lambda if self.macro_lambda is None else self.macro_lambda,
                        macro_duration=self.N)
        ex["master_advantage"] = torch.from_numpy(normalize_masked(out["advantages"], out["valid"]))
        ex["master_return"] = torch.from_numpy(out["returns"])
        ex["master_mask"] = torch.from_numpy(out["valid"] > 0)
        ex["macro_reward"] = torch.from_numpy(out["macro_reward"])

    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        return {"subpolicies": [*self.sub_means.parameters(), self.sub_log_std],
                "critic": list(self.critic.parameters()),
                "master": [*self.master.parameters(), *self.master_critic.parameters()]}

    def group_inputs(self) -> dict[str, tuple[str, ...] | None]:
        """The sub-policies read only ``obs["state"]`` (of a Dict observation); the master and critic read all."""
        return {"subpolicies": (self.state_key,) if self.state_key is not None else None, "critic": None,
                "master": None}

    def reset_group(self, name: str) -> None:
        if name == "master":
            self.master.reset_parameters()
            self.master_critic.reset_parameters()
        elif name == "critic":
            self.critic.reset_parameters()
        elif name == "subpolicies":
            self.sub_means.reset_parameters()
            with torch.no_grad():
                self.sub_log_std.fill_(self.log_std_init)
        else:
            super().reset_group(name)

    def rollout_diagnostics(self, extras: dict[str, Tensor]) -> dict[str, float]:
        """The master's choices in a rollout (``extras`` ``[T, N]``): ``mlsh/choice_frac_i`` (fraction of its
        decisions that picked sub-policy i), ``mlsh/switch_rate`` (fraction of decisions that changed the
        running sub-policy; an episode's first decision counts as one when it differs from the last episode's
        final one), ``mlsh/decisions`` and ``mlsh/macro_reward_mean`` (scaled reward per complete macro step)."""
        acted = extras["master_acted"].numpy()
        sub = extras["sub"].numpy()
        n = int(acted.sum())
        chosen = sub[acted]
        changed = acted[1:] & (sub[1:] != sub[:-1])
        mask = extras["master_mask"].numpy() if "master_mask" in extras else np.zeros_like(acted)
        out = {"mlsh/decisions": float(n),
               "mlsh/switch_rate": float(changed.sum() / max(acted[1:].sum(), 1)),
               "mlsh/macro_reward_mean": (float(extras["macro_reward"].numpy()[mask].mean()) if mask.any()
                                          else math.nan)}
        for i in range(self.k):
            out[f"mlsh/choice_frac_{i}"] = float((chosen == i).mean()) if n else math.nan
        return out
