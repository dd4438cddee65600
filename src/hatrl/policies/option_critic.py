"""Option-critic for continuous actions, trained as PPOC through the one PPO engine.

Option-critic: Bacon, Harb & Precup, "The Option-Critic Architecture", AAAI 2017 (https://arxiv.org/abs/1609.05140).
PPOC: Klissarov, Bacon, Harb & Precup, "Learnings Options End-to-End for Continuous Action Tasks", 2017
(https://arxiv.org/abs/1712.00004). Reference implementation: the DAC branch of ShangtongZhang/DeepRL
(``OC_agent.py``, ``PPOC_agent.py``; 4 options, 64x64 networks, termination regularizer 0.01, entropy 0.01).

Why PPOC and not the paper's actor-critic option-critic: every method of this project is the same PPO update
over different policies (one engine, :mod:`hatrl.algos.ppo`), so Scratch, Finetune, MCP, HAT and this baseline
differ in the policy only, not in the optimizer, batch sizes or normalization. The option-critic gradients are
kept; PPO's clipped surrogate replaces the plain likelihood-ratio step for the intra-option policies and the
policy over options.

The call-and-return execution (per env, per step ``t`` in state ``s_t``, with ``o_{t-1}`` the running option):

1. at an episode's first step no option runs: choose ``o_t ~ pi_Omega(. | s_t)``;
2. otherwise sample ``terminate_t ~ Bernoulli(beta(s_t, o_{t-1}))``; if set, choose ``o_t ~ pi_Omega(. | s_t)``
   (possibly the same option again), else ``o_t = o_{t-1}``: an option persists until its termination fires;
3. act ``a_t ~ N(mu_{o_t}(s_t), sigma_{o_t}^2)``.

The running option is the policy ``state`` (``state["option"]``, ``-1`` at an episode start).

Learning, per term (``A_t`` is the engine's GAE advantage):

* **intra-option policies**: the engine's PPO loss on ``log pi_{o_t}(a_t | s_t)`` with GAE on the option value
  ``Q(s_t, o_t)`` along the executed trajectory (so ``A_t`` estimates ``Q_U(s, o, a) - Q(s, o)``, PPOC's intra-
  option advantage). The value bootstrap at truncations and at the rollout end is
  ``U(s, o) = (1 - beta(s, o)) Q(s, o) + beta(s, o) V(s)``, the value of arriving in ``s`` with ``o`` running.
* **critic** ``Q(s, .)`` (k outputs): the engine's value loss on ``Q(s_t, o_t)``.
* **terminations**: :func:`~hatrl.algos.option_losses.termination_loss` with advantage
  ``Q(s_t, o_{t-1}) - V(s_t) + xi`` from the rollout-time critic, ``V(s) = sum_o pi_Omega(o|s) Q(s, o)``
  (PPOC's expectation under the stochastic policy over options, where Bacon's OC uses ``max_o Q``).
* **policy over options**: a clipped surrogate on ``log pi_Omega(o_t | s_t)`` at the steps where an option was
  chosen, with advantage ``G^lambda_t - V(s_t)`` (the GAE return target of ``Q(s_t, o_t)`` minus the state
  value, computed in :meth:`OptionCriticPolicy.postprocess_rollout` and normalized over the rollout's choices),
  plus ``option_entropy`` times its entropy at every state (it could terminate there).

Evaluation with ``deterministic=True`` is greedy at every level: mean action, ``argmax pi_Omega``, and terminate
iff ``beta >= 0.5`` (the most likely outcome), so an evaluation is reproducible.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor, nn

from hatrl.algos.option_losses import (
    categorical_entropy,
    masked_mean,
    masked_ppo_surrogate,
    normalize_masked,
    termination_loss,
)
from hatrl.policies.base import Obs, Policy, PolicyEval, PolicyStep
from hatrl.policies.gaussian import obs_dim_and_keys
from hatrl.policies.networks import (
    BatchedMLP,
    check_hidden,
    diag_gaussian_entropy,
    diag_gaussian_log_prob,
    flat_obs,
    mlp,
)


def sample_categorical(log_probs: Tensor) -> Tensor:
    """One sample per row of ``Categorical(logits=log_probs)`` ``[B, K] -> [B]`` by inverting the CDF.

    Equivalent to ``torch.multinomial(p, 1)``, which took ~150 us per call here (one thread), more than a whole
    flat-Gaussian rollout step; this is a few elementwise ops.
    """
    cdf = log_probs.exp().cumsum(-1)
    u = torch.rand(log_probs.shape[0], 1) * cdf[:, -1:]  # scaled by the total: exp/cumsum rounding
    return (cdf <= u).sum(-1).clamp(max=log_probs.shape[-1] - 1)


class OptionCriticPolicy(Policy):
    """k options, each a Gaussian intra-option policy and a sigmoid termination, a softmax policy over options
    and an option-value critic ``Q(s, o)``. Every network reads the whole observation (state and goal
    concatenated): option-critic has no state/goal split, and its transfer trains every parameter.

    Networks (DAC's ``OptionGaussianActorCriticNet`` layout: separate bodies per option and per role), each
    ``hidden`` (64x64) with ``activation`` (tanh, as the flat baseline):

    * ``option_means``: k MLPs (one :class:`~hatrl.policies.networks.BatchedMLP`) to the action mean, output
      gain 0.01 (near-zero initial mean, as :class:`~hatrl.policies.gaussian.GaussianPolicy`);
      ``option_log_std`` ``[k, A]``, state-independent, initialized to ``log_std_init``.
    * ``terminations``: k MLPs to a logit; ``beta = sigmoid``. Output gain 0.01: ``beta ~ 0.5`` at the start
      (DeepRL initializes this head with scale 1e-3 too), so options start short and the termination gradient
      and the deliberation cost decide how long they become.
    * ``policy_over_options``: one MLP to k logits (gain 0.01: uniform at the start).
    * ``critic``: one MLP to ``Q(s, .)`` (k outputs).

    Parameter groups: ``options``, ``terminations``, ``policy_over_options``, ``critic``.

    Args:
        observation_space: Box, or Dict of Boxes (concatenated in key order).
        action_space: Box.
        n_options: k (DAC's 4).
        deliberation_cost: ``xi`` added to the termination advantage (DAC's termination regularizer 0.01;
            in units of the scaled reward, whose returns are O(1), so it is a stronger push towards long
            options than in DeepRL, which scales nothing).
        option_entropy: weight of the entropy of ``pi_Omega`` (DAC's entropy weight 0.01). The intra-option
            Gaussians' entropy is the engine's ``--ent-coef``, as for every other method.
        termination_coef: weight of the termination loss (1: DeepRL adds the three losses unweighted).
        clip_coef: PPO clip range of the policy-over-options surrogate (the engine's default 0.2).
        hidden, activation, log_std_init: network sizes, nonlinearity, initial log-std.
        termination_hidden: the termination networks' sizes (``None``: ``hidden``, every network of one size).
            DeepRL's are 64x64 as all its networks; a termination outputs one probability, so it needs less than
            an intra-option policy does, and at the flat policy's 256x256 the k termination networks are ~40% of
            the parameters every minibatch step updates (``benchmarks/results/method_cost.md``).
    """

    def __init__(self, observation_space: gym.Space, action_space: gym.spaces.Box, *, n_options: int = 4,
                 deliberation_cost: float = 0.01, option_entropy: float = 0.01, termination_coef: float = 1.0,
                 clip_coef: float = 0.2, hidden: Sequence[int] = (64, 64), activation: str = "tanh",
                 log_std_init: float = 0.0, termination_hidden: Sequence[int] | None = None) -> None:
        super().__init__()
        if not isinstance(action_space, gym.spaces.Box):
            raise TypeError(f"OptionCriticPolicy needs a Box action space, got {action_space}")
        if n_options < 1:
            raise ValueError(f"n_options must be >= 1, got {n_options}")
        for name, v in [("deliberation_cost", deliberation_cost), ("option_entropy", option_entropy),
                        ("termination_coef", termination_coef)]:
            if v < 0:
                raise ValueError(f"{name} must be >= 0, got {v}")
        if clip_coef <= 0:
            raise ValueError(f"clip_coef must be > 0, got {clip_coef}")
        in_dim, self.obs_keys = obs_dim_and_keys(observation_space)
        # Input columns per Dict key, in concatenation order (a finetuning transfer maps them between tasks).
        self.obs_dims = ({k: int(np.prod(observation_space[k].shape)) for k in self.obs_keys}
                         if self.obs_keys is not None else None)
        act_dim = int(np.prod(action_space.shape))
        self.k = n_options
        self.deliberation_cost, self.option_entropy = float(deliberation_cost), float(option_entropy)
        self.termination_coef, self.clip_coef = float(termination_coef), float(clip_coef)
        self.log_std_init = float(log_std_init)
        hidden = tuple(hidden)
        self.option_means = BatchedMLP(n_options, in_dim, hidden, act_dim, activation, out_gain=0.01)
        self.option_log_std = nn.Parameter(torch.full((n_options, act_dim), self.log_std_init))
        if termination_hidden is not None:
            check_hidden(termination_hidden, "termination_hidden")
            if not termination_hidden:
                raise ValueError("termination_hidden must name at least one layer (or be null: hidden's sizes)")
        term_hidden = hidden if termination_hidden is None else tuple(termination_hidden)
        self.terminations = BatchedMLP(n_options, in_dim, term_hidden, 1, activation, out_gain=0.01)
        self.policy_over_options = mlp(in_dim, hidden, n_options, activation, out_gain=0.01)
        self.critic = mlp(in_dim, hidden, n_options, activation, out_gain=1.0)

    # ------------------------------------------------------------------ networks

    def betas(self, x: Tensor) -> Tensor:
        """Termination probabilities of every option: ``[B, D] -> [B, k]``."""
        return torch.sigmoid(self.terminations(x).squeeze(-1).t())

    def beta_of(self, x: Tensor, option: Tensor) -> Tensor:
        """``beta(s_b, option_b)`` ``[B]``: each row's option's termination probability (only that network runs)."""
        return torch.sigmoid(self.terminations.forward_rows(x, option).squeeze(-1))

    def _intra(self, x: Tensor, option: Tensor) -> tuple[Tensor, Tensor]:
        """Mean and log-std ``[B, A]`` of each row's option (only that option's network runs)."""
        return self.option_means.forward_rows(x, option), self.option_log_std[option]

    # ------------------------------------------------------------------ interface

    def initial_state(self, n: int) -> dict[str, Tensor]:
        return {"option": torch.full((n,), -1, dtype=torch.long)}

    def act(self, obs: Obs, state: dict[str, Tensor], deterministic: bool = False) -> PolicyStep:
        x = flat_obs(obs, self.obs_keys)
        B = x.shape[0]
        prev = state["option"]
        init = prev < 0
        prev_c = prev.clamp(min=0)
        beta_prev = self.beta_of(x, prev_c)
        logits = self.policy_over_options(x)
        log_pi = torch.log_softmax(logits, dim=-1)
        q = self.critic(x)
        if deterministic:
            terminate = beta_prev >= 0.5
            choice = logits.argmax(-1)
        else:
            terminate = torch.rand(B) < beta_prev
            choice = sample_categorical(log_pi)
        terminate = terminate & ~init
        start = init | terminate
        option = torch.where(start, choice, prev_c)
        mean, log_std = self._intra(x, option)
        actions = mean if deterministic else mean + torch.randn_like(mean) * log_std.exp()
        v = (log_pi.exp() * q).sum(-1)
        extras = {
            "option": option,
            "option_start": start,  # a new option was chosen here (episode start or termination)
            "terminate": terminate,  # the termination sample (never set at an episode start)
            "beta_prev": torch.where(init, torch.zeros_like(beta_prev), beta_prev),
            "omega_log_prob": log_pi.gather(1, option[:, None]).squeeze(1),
            "v_omega": v,
            # Q(s_t, o_{t-1}) - V(s_t) + xi: the termination advantage, with the critic of the rollout (DeepRL's
            # OC agent also takes it from the rollout's predictions).
            "termination_advantage": q.gather(1, prev_c[:, None]).squeeze(1) - v + self.deliberation_cost,
        }
        return PolicyStep(actions, diag_gaussian_log_prob(actions, mean, log_std),
                          q.gather(1, option[:, None]).squeeze(1), extras, {"option": option})

    def value(self, obs: Obs, state: dict[str, Tensor]) -> Tensor:
        """``U(s, o) = (1 - beta(s, o)) Q(s, o) + beta(s, o) V(s)`` for the running option ``o``; ``V(s)`` where
        none runs (a fresh episode)."""
        x = flat_obs(obs, self.obs_keys)
        prev = state["option"]
        prev_c = prev.clamp(min=0)[:, None]
        q = self.critic(x)
        v = (torch.softmax(self.policy_over_options(x), dim=-1) * q).sum(-1)
        beta = self.beta_of(x, prev_c[:, 0])
        u = (1.0 - beta) * q.gather(1, prev_c).squeeze(1) + beta * v
        return torch.where(prev < 0, v, u)

    def evaluate(self, obs: Obs, actions: Tensor, extras: dict[str, Tensor]) -> PolicyEval:
        x = flat_obs(obs, self.obs_keys)
        option = extras["option"].long()
        prev = extras["state/option"].long()
        mean, log_std = self._intra(x, option)
        q = self.critic(x)
        logits = self.policy_over_options(x)
        beta_prev = self.beta_of(x, prev.clamp(min=0))
        ev_extras = {
            "beta_prev": beta_prev, "not_init": prev >= 0,
            "termination_advantage": extras["termination_advantage"],
            "omega_log_prob": torch.log_softmax(logits, -1).gather(1, option[:, None]).squeeze(1),
            "omega_log_prob_old": extras["omega_log_prob"], "omega_advantage": extras["omega_advantage"],
            "option_start": extras["option_start"], "omega_entropy": categorical_entropy(logits),
        }
        return PolicyEval(diag_gaussian_log_prob(actions, mean, log_std), diag_gaussian_entropy(log_std),
                          q.gather(1, option[:, None]).squeeze(1), ev_extras)

    def auxiliary_loss(self, obs: Obs, ev: PolicyEval) -> tuple[Tensor, dict[str, Tensor]]:
        e = ev.extras
        term, term_metrics = termination_loss(e["beta_prev"], e["termination_advantage"], e["not_init"])
        omega, omega_metrics = masked_ppo_surrogate(e["omega_log_prob"], e["omega_log_prob_old"],
                                                    e["omega_advantage"], e["option_start"],
                                                    clip_coef=self.clip_coef)
        entropy = e["omega_entropy"].mean()
        loss = self.termination_coef * term + omega - self.option_entropy * entropy
        metrics = {f"oc/{k}": v for k, v in term_metrics.items()}
        metrics.update({"oc/omega_policy_loss": omega.detach(), "oc/omega_entropy": entropy.detach(),
                        "oc/omega_approx_kl": omega_metrics["approx_kl"],
                        "oc/omega_clip_fraction": omega_metrics["clip_fraction"],
                        "oc/beta_mean": masked_mean(e["beta_prev"].detach(), e["not_init"])})
        return loss, metrics

    def postprocess_rollout(self, roll: dict[str, Any], gamma: float, gae_lambda: float) -> None:
        """Add ``omega_advantage`` ``[T, N]``: ``G^lambda_t - V(s_t)`` where an option was chosen (normalized over
        the rollout's choices, since a minibatch holds only a few of them), 0 elsewhere."""
        ex = roll["extras"]
        start = ex["option_start"].numpy()
        adv = roll["returns"] - ex["v_omega"].numpy()
        ex["omega_advantage"] = torch.from_numpy(normalize_masked(adv, start))

    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        return {"options": [*self.option_means.parameters(), self.option_log_std],
                "terminations": list(self.terminations.parameters()),
                "policy_over_options": list(self.policy_over_options.parameters()),
                "critic": list(self.critic.parameters())}

    def reset_group(self, name: str) -> None:
        if name == "options":
            self.option_means.reset_parameters()
            with torch.no_grad():
                self.option_log_std.fill_(self.log_std_init)
        elif name in ("terminations", "policy_over_options", "critic"):
            getattr(self, name).reset_parameters()
        else:
            super().reset_group(name)

    def rollout_diagnostics(self, extras: dict[str, Tensor]) -> dict[str, float]:
        """Option usage, termination rate and durations of a rollout (``extras`` ``[T, N]``).

        ``oc/termination_rate``: fraction of the steps with a running option where it terminated.
        ``oc/option_duration_mean``: mean length (env steps) of the option executions that start and end in
        this rollout (an episode end ends one too); NaN when there is none. ``oc/option_frac_i``: fraction of
        the steps option i ran. ``oc/switch_fraction``: fraction of terminations after which the policy over
        options picked a different option.
        """
        option = extras["option"].numpy()
        start = extras["option_start"].numpy()
        terminate = extras["terminate"].numpy()
        running = ~(start & ~terminate)  # every step but the episode starts had an option running
        durations: list[int] = []
        for n in range(option.shape[1]):
            s = np.flatnonzero(start[:, n])
            durations.extend(np.diff(s).tolist())
        switched = terminate[1:] & (option[1:] != option[:-1])
        out = {
            "oc/termination_rate": float(terminate.sum() / max(running.sum(), 1)),
            "oc/option_duration_mean": float(np.mean(durations)) if durations else math.nan,
            "oc/switch_fraction": float(switched.sum() / max(terminate[1:].sum(), 1)),
        }
        for i in range(self.k):
            out[f"oc/option_frac_{i}"] = float((option == i).mean())
        return out
