"""The flat Gaussian policy's fast path (:class:`~hatrl.policies.gaussian.GaussianPolicy`)."""

from __future__ import annotations

from collections.abc import Collection

import numpy as np
import torch
from torch import Tensor, nn

from hatrl.kernels.base import LossGrads, NumpyObs, PolicyKernels
from hatrl.kernels.nets import ACTIVATION_GRADS, NumpyMLP, SideBySideNumpy
from hatrl.policies.base import Policy, PolicyStep
from hatrl.policies.gaussian import GaussianPolicy
from hatrl.policies.networks import LOG_2PI


def _std_and_log_prob_const(tensors: list[np.ndarray]) -> tuple[np.ndarray, np.float32]:
    """``(std, sum(log_std) + A/2 log(2 pi))`` from ``[log_std]``: what sampling needs, once per update."""
    log_std = tensors[0]
    return np.exp(log_std), np.float32(log_std.sum() + 0.5 * LOG_2PI * log_std.shape[0])


class FlatKernels(PolicyKernels):
    """:class:`GaussianPolicy` in numpy: inference with the actor and critic as one side-by-side MLP
    (:class:`SideBySideNumpy`), and the closed-form gradient of the PPO loss through both MLPs."""

    grad_modes = ("numpy", "numpy-flat")  # the two numpy paths differ only in the composite's gradient

    def __init__(self, policy: GaussianPolicy) -> None:
        self.policy = policy
        self.actor, self.critic = NumpyMLP(policy.mean_net), NumpyMLP(policy.critic)
        self._net: SideBySideNumpy | None = None
        self._eps: Tensor | None = None

    @staticmethod
    def applies(policy: Policy) -> bool:
        # A subclass that changes what acting or the loss computes keeps the plain path.
        cls = type(policy)
        return (isinstance(policy, GaussianPolicy) and cls.act is GaussianPolicy.act
                and cls.value is GaussianPolicy.value and cls.evaluate is GaussianPolicy.evaluate
                and cls.auxiliary_loss is Policy.auxiliary_loss
                and policy.mean_net.act in ACTIVATION_GRADS and policy.critic.act in ACTIVATION_GRADS
                and all(q.dtype == torch.float32 and q.device.type == "cpu" for q in policy.parameters()))

    def _x(self, obs: NumpyObs) -> np.ndarray:
        keys = self.policy.obs_keys
        return np.concatenate([obs[k] for k in keys], axis=-1) if keys is not None else obs

    def act(self, obs: NumpyObs, state: dict[str, Tensor], deterministic: bool = False) -> PolicyStep:
        """The same distribution and the same draws from torch's generator as :meth:`GaussianPolicy.act` (so
        seeding and resume are unchanged); values agree with it to float32 rounding."""
        pol = self.policy
        net = self._net
        if net is None or net.mlps[0] is not pol.mean_net or net.mlps[1] is not pol.critic \
                or net.tensors[0] is not pol.log_std:
            net = self._net = SideBySideNumpy([pol.mean_net, pol.critic], [pol.log_std],
                                              derive=_std_and_log_prob_const)
        out = net(self._x(obs))
        std, const = net.derived
        a_dim = std.shape[0]
        mean, value = out[:, :a_dim], out[:, a_dim]
        if deterministic:
            actions, log_prob = mean, np.full(mean.shape[0], -const, np.float32)
        else:
            buf = self._eps
            if buf is None or buf.shape != mean.shape:
                buf = self._eps = torch.empty(mean.shape)
            eps = buf.normal_().numpy()  # the same draws as torch.randn(mean.shape), without allocating
            actions = mean + eps * std
            log_prob = np.einsum("ij,ij->i", eps, eps)
            log_prob *= np.float32(-0.5)
            log_prob -= const
        return PolicyStep(torch.from_numpy(actions), torch.from_numpy(log_prob), torch.from_numpy(value))

    def value(self, obs: NumpyObs, state: dict[str, Tensor]) -> np.ndarray:
        return self.critic.forward(self._x(obs))[:, 0]

    def loss_grads(self, obs: NumpyObs, actions: np.ndarray, extras: dict[str, np.ndarray], loss: LossGrads,
                   grads: dict[nn.Parameter, np.ndarray], trainable: Collection[str]) -> tuple[float, dict[str, float]]:
        """With ``z = (a - mean) / std``: d log N / d mean = z / std, d log N / d log_std = z^2 - 1, and the
        entropy sum(log_std) + A/2 (1 + log 2 pi) has gradient 1 per log-std entry. No auxiliary loss."""
        pol = self.policy
        x = self._x(obs)
        mean, a_in = self.actor.forward_keep(x)
        value, c_in = self.critic.forward_keep(x)
        log_std = pol.log_std.detach().numpy()
        inv_std = np.exp(-log_std)
        z = (actions - mean) * inv_std
        log_prob = -(0.5 * (z * z) + log_std).sum(-1) - np.float32(0.5 * LOG_2PI * log_std.shape[0])
        entropy = np.full(x.shape[0], (log_std + np.float32(0.5 * (1.0 + LOG_2PI))).sum(), np.float32)
        total, metrics, d_lp, d_ent, d_v = loss(log_prob, entropy, value[:, 0])
        if "actor" in trainable:
            self.actor.backward(a_in, mean, (d_lp[:, None] * z) * inv_std, grads)
            g_log_std = grads[pol.log_std]
            np.matmul(d_lp, z * z - 1.0, out=g_log_std)
            g_log_std += d_ent.sum()
        if "critic" in trainable:
            self.critic.backward(c_in, value, d_v[:, None], grads)
        return total, metrics
