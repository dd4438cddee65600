"""The option-critic (PPOC) policy's fast path (:class:`~hatrl.policies.option_critic.OptionCriticPolicy`):
inference and the closed-form gradient of its training loss.

Each row needs one option's networks only (the running option's termination, the chosen option's Gaussian):
:class:`~hatrl.kernels.nets.NumpyBatchedRows` runs those alone, as
:meth:`~hatrl.policies.networks.BatchedMLP.forward_rows` does in torch. The loss is the engine's PPO loss on the
intra-option log-density, entropy and ``Q(s, o)``, plus :meth:`OptionCriticPolicy.auxiliary_loss`:

* intra-option Gaussian, ``z = (a - mean) / std``: d log N / d mean = z / std, d log N / d log_std = z^2 - 1,
  d entropy / d log_std = 1 (each row's option's log-std row);
* critic: the value is ``Q(s, .)`` at the row's option;
* terminations, ``beta = sigmoid(l)``: the masked mean of ``beta * adv`` (adv is data), d l = c adv m / n
  beta (1 - beta);
* policy over options, ``log pi = log_softmax(logits)``: PPO's clipped surrogate on ``log pi(o)`` at the option
  starts (its gradient through the ratio where it is the larger term or the clamp passes it, as
  :func:`~hatrl.kernels.losses.ppo_loss_grads`), d logits = d log pi(o) (onehot(o) - pi); the entropy
  ``H = -sum pi log pi`` has d H / d logits = -pi (log pi + H).

Equal to autograd of the torch policy's loss to float32 rounding (``tests/test_option_kernels.py``).
"""

from __future__ import annotations

from collections.abc import Callable, Collection

import numpy as np
import torch
from torch import Tensor, nn

from hatrl.kernels.base import LossGrads, NumpyObs, PolicyKernels
from hatrl.kernels.choices import (
    Draws,
    categorical_grads,
    choose,
    clipped_surrogate,
    gaussian_grads,
    gaussian_terms,
    log_softmax,
)
from hatrl.kernels.nets import ACTIVATION_GRADS, NumpyBatchedRows, NumpyMLP, SideBySideNumpy
from hatrl.policies.base import Policy, PolicyStep
from hatrl.policies.option_critic import OptionCriticPolicy


def _sigmoid(z: np.ndarray) -> np.ndarray:
    """``1 / (1 + exp(-z))`` through ``logaddexp``: no overflow (and no warning) at large negative logits."""
    return np.exp(-np.logaddexp(np.float32(0.0), -z))


def _masked_mean(x: np.ndarray, mask: np.ndarray) -> float:
    n = max(float(mask.sum()), 1.0)
    return float((x * mask).sum() / n)


class OptionCriticKernels(PolicyKernels):
    """:class:`OptionCriticPolicy` in numpy: :meth:`act`, :meth:`value` and :meth:`loss_grads` (module docstring)."""

    grad_modes = ("numpy",)

    def __init__(self, policy: OptionCriticPolicy) -> None:
        self.policy = policy
        self.means = NumpyBatchedRows(policy.option_means)
        self.terminations = NumpyBatchedRows(policy.terminations)
        self.omega = NumpyMLP(policy.policy_over_options)
        self.critic = NumpyMLP(policy.critic)
        self.draws = Draws()
        self._side: SideBySideNumpy | Callable[[np.ndarray], np.ndarray] | None = None

    @staticmethod
    def applies(policy: Policy) -> bool:
        cls = type(policy)
        return (isinstance(policy, OptionCriticPolicy)
                and all(getattr(cls, m) is getattr(OptionCriticPolicy, m)
                        for m in ("act", "value", "evaluate", "auxiliary_loss", "_intra", "beta_of"))
                and all(net.act in ACTIVATION_GRADS for net in (policy.option_means, policy.terminations,
                                                                policy.policy_over_options, policy.critic))
                and all(q.dtype == torch.float32 and q.device.type == "cpu" for q in policy.parameters()))

    def _x(self, obs: NumpyObs) -> np.ndarray:
        keys = self.policy.obs_keys
        return np.concatenate([obs[k] for k in keys], axis=-1) if keys is not None else obs

    def _beta(self, x: np.ndarray, option: np.ndarray) -> np.ndarray:
        return _sigmoid(self.terminations.forward(x, option)[:, 0])

    def act(self, obs: NumpyObs, state: dict[str, Tensor], deterministic: bool = False) -> PolicyStep:
        """The same call-and-return step and the same draws from torch's generator, in the same order, as
        :meth:`OptionCriticPolicy.act` (the termination's uniform, the choice's uniform, the action's normal)."""
        pol = self.policy
        x = self._x(obs)
        B, k = x.shape[0], pol.k
        prev = state["option"].numpy()
        init = prev < 0
        prev_c = np.maximum(prev, 0)
        beta_prev = self._beta(x, prev_c)
        out = self._omega_critic()(x)  # the policy over options and the critic side by side: [logits, Q]
        logits, q = out[:, :k], out[:, k:]
        shifted = logits - logits.max(-1, keepdims=True)
        e = np.exp(shifted)
        total = e.sum(-1, keepdims=True)
        pi, log_pi = e / total, shifted - np.log(total)
        if deterministic:
            terminate = beta_prev >= 0.5
            choice = logits.argmax(-1)
        else:  # the draws of torch.rand(B), then of sample_categorical's torch.rand(B, 1)
            terminate = self.draws.uniform(B, 0) < beta_prev
            choice = choose(log_pi, self.draws.uniform(B, 1))
        terminate &= ~init
        start = init | terminate
        option = np.where(start, choice, prev_c)
        mean = self.means.forward(x, option)
        actions, log_prob = self.draws.gaussian(mean, pol.option_log_std.detach().numpy()[option], deterministic)
        rows = np.arange(B)
        v = (pi * q).sum(-1)
        option_t = torch.from_numpy(option)
        extras = {
            "option": option_t,
            "option_start": torch.from_numpy(start),
            "terminate": torch.from_numpy(terminate),
            "beta_prev": torch.from_numpy(np.where(init, np.float32(0.0), beta_prev)),
            "omega_log_prob": torch.from_numpy(log_pi[rows, option]),
            "v_omega": torch.from_numpy(v),
            "termination_advantage": torch.from_numpy(q[rows, prev_c] - v + np.float32(pol.deliberation_cost)),
        }
        return PolicyStep(torch.from_numpy(actions), torch.from_numpy(log_prob),
                          torch.from_numpy(q[rows, option]), extras, {"option": option_t})

    def _omega_critic(self) -> SideBySideNumpy | Callable[[np.ndarray], np.ndarray]:
        """The policy over options and the critic as one network (both read the whole observation), or one after
        the other where their shapes differ."""
        pol = self.policy
        if self._side is None:
            try:
                self._side = SideBySideNumpy([pol.policy_over_options, pol.critic])
            except ValueError:
                self._side = lambda x: np.concatenate([self.omega.forward(x), self.critic.forward(x)], -1)
        return self._side

    def value(self, obs: NumpyObs, state: dict[str, Tensor]) -> np.ndarray:
        x = self._x(obs)
        prev = state["option"].numpy()
        prev_c = np.maximum(prev, 0)
        q = self.critic.forward(x)
        logits = self.omega.forward(x)
        v = (np.exp(log_softmax(logits)) * q).sum(-1)
        beta = self._beta(x, prev_c)
        u = (np.float32(1.0) - beta) * q[np.arange(x.shape[0]), prev_c] + beta * v
        return np.where(prev < 0, v, u).astype(np.float32, copy=False)

    def loss_grads(self, obs: NumpyObs, actions: np.ndarray, extras: dict[str, np.ndarray], loss: LossGrads,
                   grads: dict[nn.Parameter, np.ndarray], trainable: Collection[str]) -> tuple[float, dict[str, float]]:
        """:meth:`OptionCriticPolicy.evaluate`, the PPO loss, :meth:`OptionCriticPolicy.auxiliary_loss` and the
        backward pass into the groups in ``trainable`` (module docstring)."""
        pol = self.policy
        x = self._x(obs)
        B = x.shape[0]
        rows = np.arange(B)
        option = extras["option"].astype(np.int64, copy=False)
        prev = extras["state/option"].astype(np.int64, copy=False)
        prev_c = np.maximum(prev, 0)

        # the engine's PPO loss on the intra-option policy and Q(s, o)
        mean, m_kept = self.means.forward_keep(x, option)
        log_prob, entropy, z, inv_std = gaussian_terms(actions, mean, pol.option_log_std.detach().numpy()[option])
        q, c_in = self.critic.forward_keep(x)
        total, metrics, d_lp, d_ent, d_v = loss(log_prob, entropy, q[rows, option])

        # the auxiliary loss: terminations, the policy over options' surrogate and entropy
        t_out, t_kept = self.terminations.forward_keep(x, prev_c)
        beta = _sigmoid(t_out[:, 0])
        not_init = (prev >= 0).astype(np.float32)
        n_ni = np.float32(max(float(not_init.sum()), 1.0))
        adv_t = extras["termination_advantage"]
        term = float((beta * adv_t * not_init).sum() / n_ni)
        logits, o_in = self.omega.forward_keep(x)
        log_pi = log_softmax(logits)
        omega, d_lpo, m = clipped_surrogate(log_pi[rows, option], extras["omega_log_prob"], extras["omega_advantage"],
                                            extras["option_start"].astype(np.float32), pol.clip_coef)
        ent = float(-(np.exp(log_pi) * log_pi).sum(-1).mean())
        total = total + pol.termination_coef * term + omega - pol.option_entropy * ent
        metrics = {**metrics,
                   "oc/termination_loss": term, "oc/termination_advantage": _masked_mean(adv_t, not_init),
                   "oc/omega_policy_loss": omega, "oc/omega_entropy": ent,
                   "oc/omega_approx_kl": m["approx_kl"], "oc/omega_clip_fraction": m["clip_fraction"],
                   "oc/beta_mean": _masked_mean(beta, not_init)}

        if "options" in trainable:
            d_mean, grads[pol.option_log_std][...] = gaussian_grads(d_lp, d_ent, z, inv_std, option, pol.k)
            self.means.backward(m_kept, d_mean, grads)
        if "critic" in trainable:
            d_q = np.zeros_like(q)
            d_q[rows, option] = d_v
            self.critic.backward(c_in, q, d_q, grads)
        if "terminations" in trainable:
            d_beta = np.float32(pol.termination_coef) * adv_t * not_init / n_ni
            d_l = (d_beta * beta * (np.float32(1.0) - beta)).astype(np.float32)[:, None]
            self.terminations.backward(t_kept, d_l, grads)
        if "policy_over_options" in trainable:
            d_logits = categorical_grads(d_lpo, log_pi, option, -pol.option_entropy / B)
            self.omega.backward(o_in, logits, d_logits, grads)
        return total, metrics
