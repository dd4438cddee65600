"""The MLSH policy's fast path (:class:`~hatrl.policies.mlsh.MLSHPolicy`): inference and the closed-form gradient
of its training loss.

Each row runs its own sub-policy only (:class:`~hatrl.kernels.nets.NumpyBatchedRows`), the master only where it
acts (inference) or decided (the loss: its complete decisions). The loss is the engine's PPO loss on the
sub-policy's log-density, entropy and the low-level critic ``V(s, g, onehot(k), c / N)``, plus
:meth:`MLSHPolicy.auxiliary_loss` at the decisions: PPO's clipped surrogate on ``log pi_M(k)`` (its gradient
through the ratio where it is the larger term or the clamp passes it, as
:func:`~hatrl.kernels.losses.ppo_loss_grads`; d logits = d log pi_M(k) (onehot(k) - pi_M)), ``master_vf_coef``
times the master critic's squared error / 2 and ``-master_entropy`` times the entropy ``H`` (d H / d logits =
-pi_M (log pi_M + H)), each a mean over the decisions. The sub-policy's Gaussian as the option-critic kernels'
(:mod:`hatrl.kernels.option_critic`).

Equal to autograd of the torch policy's loss to float32 rounding (``tests/test_option_kernels.py``).
"""

from __future__ import annotations

from collections.abc import Collection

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
from hatrl.kernels.nets import ACTIVATION_GRADS, NumpyBatchedRows, NumpyMLP
from hatrl.policies.base import Policy, PolicyStep
from hatrl.policies.mlsh import MLSHPolicy


class MLSHKernels(PolicyKernels):
    """:class:`MLSHPolicy` in numpy: :meth:`act`, :meth:`value` and :meth:`loss_grads` (module docstring)."""

    grad_modes = ("numpy",)

    def __init__(self, policy: MLSHPolicy) -> None:
        self.policy = policy
        self.subs = NumpyBatchedRows(policy.sub_means)
        self.critic = NumpyMLP(policy.critic)
        self.master = NumpyMLP(policy.master)
        self.master_critic = NumpyMLP(policy.master_critic)
        self.draws = Draws()

    @staticmethod
    def applies(policy: Policy) -> bool:
        cls = type(policy)
        return (isinstance(policy, MLSHPolicy)
                and all(getattr(cls, m) is getattr(MLSHPolicy, m)
                        for m in ("act", "value", "evaluate", "auxiliary_loss", "_inputs", "_critic", "_sub"))
                and all(net.act in ACTIVATION_GRADS for net in (policy.sub_means, policy.critic, policy.master,
                                                                policy.master_critic))
                and all(q.dtype == torch.float32 and q.device.type == "cpu" for q in policy.parameters()))

    def _inputs(self, obs: NumpyObs) -> tuple[np.ndarray, np.ndarray]:
        pol = self.policy
        x = np.concatenate([obs[k] for k in pol.obs_keys], axis=-1) if pol.obs_keys is not None else obs
        return x, (obs[pol.state_key] if pol.state_key is not None else x)

    def _critic_input(self, x: np.ndarray, sub: np.ndarray, counter: np.ndarray) -> np.ndarray:
        pol = self.policy
        onehot = (sub[:, None] == np.arange(pol.k)).astype(np.float32)
        phase = (counter % pol.N).astype(np.float32) / np.float32(pol.N)
        return np.concatenate([x, onehot, phase[:, None]], axis=-1)

    def act(self, obs: NumpyObs, state: dict[str, Tensor], deterministic: bool = False) -> PolicyStep:
        """The same step and the same draws from torch's generator, in the same order, as :meth:`MLSHPolicy.act`
        (the master's uniform at its steps, the action's normal)."""
        pol = self.policy
        x, s = self._inputs(obs)
        counter, sub = state["counter"].numpy(), state["sub"].numpy()
        acts = counter % pol.N == 0
        if acts.any():
            logits = self.master.forward(x)
            log_pi = log_softmax(logits)
            if deterministic:
                choice = logits.argmax(-1)
            else:  # the draws of sample_categorical's torch.rand(B, 1)
                choice = choose(log_pi, self.draws.uniform(x.shape[0]))
            sub = np.where(acts, choice, sub).astype(np.int64)
            master_log_prob = np.where(acts, log_pi[np.arange(x.shape[0]), sub], np.float32(0.0)).astype(np.float32)
        else:
            master_log_prob = np.zeros(x.shape[0], np.float32)
        mean = self.subs.forward(s, sub)
        actions, log_prob = self.draws.gaussian(mean, pol.sub_log_std.detach().numpy()[sub], deterministic)
        sub_t = torch.from_numpy(sub)
        extras = {"sub": sub_t, "master_acted": torch.from_numpy(acts),
                  "master_log_prob": torch.from_numpy(master_log_prob),
                  "master_value": torch.from_numpy(self.master_critic.forward(x)[:, 0])}
        value = self.critic.forward(self._critic_input(x, sub, counter))[:, 0]
        return PolicyStep(torch.from_numpy(actions), torch.from_numpy(log_prob.astype(np.float32, copy=False)),
                          torch.from_numpy(value), extras, {"sub": sub_t, "counter": torch.from_numpy(counter + 1)})

    def value(self, obs: NumpyObs, state: dict[str, Tensor]) -> np.ndarray:
        pol = self.policy
        x, _ = self._inputs(obs)
        counter, sub = state["counter"].numpy(), state["sub"].numpy()
        v = self.critic.forward(self._critic_input(x, sub, counter))[:, 0]
        choose = counter % pol.N == 0
        if choose.any():
            B, k = x.shape[0], pol.k
            probs = np.exp(log_softmax(self.master.forward(x)))
            all_k = np.tile(np.arange(k), B)
            v_k = self.critic.forward(self._critic_input(np.repeat(x, k, 0), all_k,
                                                         np.zeros_like(all_k)))[:, 0].reshape(B, k)
            v = np.where(choose, (probs * v_k).sum(-1), v)
        return v.astype(np.float32, copy=False)

    def loss_grads(self, obs: NumpyObs, actions: np.ndarray, extras: dict[str, np.ndarray], loss: LossGrads,
                   grads: dict[nn.Parameter, np.ndarray], trainable: Collection[str]) -> tuple[float, dict[str, float]]:
        """:meth:`MLSHPolicy.evaluate`, the PPO loss, :meth:`MLSHPolicy.auxiliary_loss` and the backward pass into
        the groups in ``trainable`` (module docstring)."""
        pol = self.policy
        x, s = self._inputs(obs)
        sub = extras["sub"].astype(np.int64, copy=False)
        counter = extras["state/counter"].astype(np.int64, copy=False)
        mean, m_kept = self.subs.forward_keep(s, sub)
        log_prob, entropy, z, inv_std = gaussian_terms(actions, mean, pol.sub_log_std.detach().numpy()[sub])
        value, c_in = self.critic.forward_keep(self._critic_input(x, sub, counter))
        total, metrics, d_lp, d_ent, d_v = loss(log_prob, entropy, value[:, 0])

        # the master, at its complete decisions only
        sel = np.flatnonzero(extras["master_mask"])
        D = sel.shape[0]
        n = np.float32(max(D, 1))
        x_m, sub_m = x[sel], sub[sel]
        logits, l_in = self.master.forward_keep(x_m)
        log_pi = log_softmax(logits)
        pg, d_lpm, m = clipped_surrogate(log_pi[np.arange(D), sub_m], extras["master_log_prob"][sel],
                                         extras["master_advantage"][sel], np.ones(D, np.float32), pol.master_clip)
        mv, v_in = self.master_critic.forward_keep(x_m)
        err = mv[:, 0] - extras["master_return"][sel]
        vf = float(0.5 * (err * err).sum() / n)
        ent = float(-(np.exp(log_pi) * log_pi).sum() / n)
        total = total + pg + pol.master_vf_coef * vf - pol.master_entropy * ent
        metrics = {**metrics, "mlsh/master_policy_loss": pg, "mlsh/master_value_loss": vf,
                   "mlsh/master_entropy": ent, "mlsh/master_approx_kl": m["approx_kl"],
                   "mlsh/master_clip_fraction": m["clip_fraction"]}

        if "subpolicies" in trainable:
            d_mean, grads[pol.sub_log_std][...] = gaussian_grads(d_lp, d_ent, z, inv_std, sub, pol.k)
            self.subs.backward(m_kept, d_mean, grads)
        if "critic" in trainable:
            self.critic.backward(c_in, value, d_v[:, None], grads)
        if "master" in trainable:
            self.master.backward(l_in, logits, categorical_grads(d_lpm, log_pi, sub_m, -pol.master_entropy / n),
                                 grads)
            self.master_critic.backward(v_in, mv, (np.float32(pol.master_vf_coef) / n * err)[:, None]
                                        .astype(np.float32, copy=False), grads)
        return total, metrics
