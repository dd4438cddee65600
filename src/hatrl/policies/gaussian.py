"""The flat Gaussian policy: the Scratch and Finetune baselines, and the policy of plain PPO."""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor, nn

from hatrl.policies.base import LossGrads, NumpyObs, Obs, Policy, PolicyEval, PolicyStep
from hatrl.policies.networks import (
    LOG_2PI,
    NUMPY_ACTIVATION_GRADS,
    SideBySideNumpy,
    diag_gaussian_entropy,
    diag_gaussian_log_prob,
    flat_obs,
    mlp,
)


def obs_dim_and_keys(space: gym.Space) -> tuple[int, list[str] | None]:
    """Flat input size of a Box or Dict(Box...) space and the Dict keys in concatenation order."""
    if isinstance(space, gym.spaces.Dict):
        keys = list(space.spaces)
        return sum(int(np.prod(space[k].shape)) for k in keys), keys
    if isinstance(space, gym.spaces.Box):
        return int(np.prod(space.shape)), None
    raise TypeError(f"observation space {space} is not a Box or a Dict of Boxes")


def _std_and_log_prob_const(tensors: list[np.ndarray]) -> tuple[np.ndarray, np.float32]:
    """``(std, sum(log_std) + A/2 log(2 pi))`` from ``[log_std]``: what sampling needs, once per update."""
    log_std = tensors[0]
    return np.exp(log_std), np.float32(log_std.sum() + 0.5 * LOG_2PI * log_std.shape[0])


class GaussianPolicy(Policy):
    """MLP mean, state-independent log-std, separate MLP critic (the SB3/CleanRL MuJoCo PPO policy).

    Parameter groups: ``actor`` (mean network and log-std) and ``critic``.

    Args:
        observation_space: Box, or Dict of Boxes (concatenated in key order).
        action_space: Box.
        hidden: hidden sizes of both networks (64x64 as in SB3/CleanRL for MuJoCo).
        activation: ``tanh`` (SB3/CleanRL default for PPO on MuJoCo).
        log_std_init: initial log-std (0: unit std, as SB3/CleanRL).
    """

    def __init__(self, observation_space: gym.Space, action_space: gym.spaces.Box,
                 hidden: Sequence[int] = (64, 64), activation: str = "tanh", log_std_init: float = 0.0) -> None:
        super().__init__()
        if not isinstance(action_space, gym.spaces.Box):
            raise TypeError(f"GaussianPolicy needs a Box action space, got {action_space}")
        in_dim, self.obs_keys = obs_dim_and_keys(observation_space)
        # Input columns per Dict key, in concatenation order (a transfer maps them between tasks).
        self.obs_dims = ({k: int(np.prod(observation_space[k].shape)) for k in self.obs_keys}
                         if self.obs_keys is not None else None)
        act_dim = int(np.prod(action_space.shape))
        self.mean_net = mlp(in_dim, hidden, act_dim, activation, out_gain=0.01)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))
        self.critic = mlp(in_dim, hidden, 1, activation, out_gain=1.0)

    def _dist(self, obs: Obs) -> tuple[Tensor, Tensor, Tensor]:
        x = flat_obs(obs, self.obs_keys)
        mean = self.mean_net(x)
        return x, mean, self.log_std.expand_as(mean)

    def act(self, obs: Obs, state: dict[str, Tensor], deterministic: bool = False) -> PolicyStep:
        if not torch.is_grad_enabled():  # the rollout: numpy at batch 1 costs a third of torch's dispatch
            return self._act_numpy(obs, deterministic)
        x = flat_obs(obs, self.obs_keys)
        mean = self.mean_net(x)
        if deterministic:
            actions, log_prob = mean, diag_gaussian_log_prob(mean, mean, self.log_std.expand_as(mean))
        else:
            # With a = mean + std * eps, log N(a) = -|eps|^2/2 - sum(log std) - A/2 log(2 pi): no division needed.
            eps = torch.randn_like(mean)
            actions = mean + eps * self.log_std.exp()
            log_prob = -0.5 * eps.pow(2).sum(-1) - (self.log_std.sum() + 0.5 * LOG_2PI * mean.shape[-1])
        return PolicyStep(actions, log_prob, self.critic(x).squeeze(-1))

    def _act_numpy(self, obs: Obs, deterministic: bool) -> PolicyStep:
        """:meth:`act` in numpy, actor and critic as one side-by-side MLP (:class:`SideBySideNumpy`): the same
        distribution and the same draws from torch's generator (so seeding and resume are unchanged); values
        agree with the torch path to float32 rounding."""
        x = flat_obs(obs, self.obs_keys).numpy()
        net = self.__dict__.get("_np_net")
        if net is None or net.mlps[0] is not self.mean_net or net.mlps[1] is not self.critic \
                or net.tensors[0] is not self.log_std:
            net = self.__dict__["_np_net"] = SideBySideNumpy([self.mean_net, self.critic], [self.log_std],
                                                             derive=_std_and_log_prob_const)
        out = net(x)
        std, const = net.derived
        a_dim = std.shape[0]
        mean, value = out[:, :a_dim], out[:, a_dim]
        if deterministic:
            actions, log_prob = mean, np.full(mean.shape[0], -const, np.float32)
        else:
            buf = self.__dict__.get("_eps")
            if buf is None or buf.shape != mean.shape:
                buf = self.__dict__["_eps"] = torch.empty(mean.shape)
            eps = buf.normal_().numpy()  # the same draws as torch.randn(mean.shape), without allocating
            actions = mean + eps * std
            log_prob = np.einsum("ij,ij->i", eps, eps)
            log_prob *= np.float32(-0.5)
            log_prob -= const
        return PolicyStep(torch.from_numpy(actions), torch.from_numpy(log_prob), torch.from_numpy(value))

    def evaluate(self, obs: Obs, actions: Tensor, extras: dict[str, Tensor]) -> PolicyEval:
        x, mean, log_std = self._dist(obs)
        return PolicyEval(diag_gaussian_log_prob(actions, mean, log_std), diag_gaussian_entropy(log_std),
                          self.critic(x).squeeze(-1))

    def supports_numpy_grads(self) -> bool:
        # A subclass that changes what the loss sees (evaluate, an auxiliary loss) falls back to autograd.
        cls = type(self)
        return (cls.evaluate is GaussianPolicy.evaluate and cls.auxiliary_loss is Policy.auxiliary_loss
                and self.mean_net.act in NUMPY_ACTIVATION_GRADS and self.critic.act in NUMPY_ACTIVATION_GRADS
                and all(q.dtype == torch.float32 and q.device.type == "cpu" for q in self.parameters()))

    def loss_grads_numpy(self, obs: NumpyObs, actions: np.ndarray, extras: dict[str, np.ndarray],
                         loss: LossGrads, grads: dict[nn.Parameter, np.ndarray]) -> tuple[float, dict[str, float]]:
        """:meth:`evaluate`, the loss and the backward pass in numpy (see :meth:`Policy.loss_grads_numpy`).

        With ``z = (a - mean) / std``: d log N / d mean = z / std, d log N / d log_std = z^2 - 1, and the
        entropy sum(log_std) + A/2 (1 + log 2 pi) has gradient 1 per log-std entry. No auxiliary loss."""
        x = (np.concatenate([obs[k] for k in self.obs_keys], axis=-1) if self.obs_keys is not None
             else obs)
        mean, a_in = self.mean_net.forward_keep_numpy(x)
        value, c_in = self.critic.forward_keep_numpy(x)
        log_std = self.log_std.detach().numpy()
        inv_std = np.exp(-log_std)
        z = (actions - mean) * inv_std
        log_prob = -(0.5 * (z * z) + log_std).sum(-1) - np.float32(0.5 * LOG_2PI * log_std.shape[0])
        entropy = np.full(x.shape[0], (log_std + np.float32(0.5 * (1.0 + LOG_2PI))).sum(), np.float32)
        total, metrics, d_lp, d_ent, d_v = loss(log_prob, entropy, value[:, 0])
        self.mean_net.backward_numpy(a_in, mean, (d_lp[:, None] * z) * inv_std, grads)
        g_log_std = grads[self.log_std]
        np.matmul(d_lp, z * z - 1.0, out=g_log_std)
        g_log_std += d_ent.sum()
        self.critic.backward_numpy(c_in, value, d_v[:, None], grads)
        return total, metrics

    def value(self, obs: Obs, state: dict[str, Tensor]) -> Tensor:
        x = flat_obs(obs, self.obs_keys)
        if not torch.is_grad_enabled():
            return torch.from_numpy(self.critic.forward_numpy(x.numpy())[:, 0])
        return self.critic(x).squeeze(-1)

    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        return {"actor": [*self.mean_net.parameters(), self.log_std], "critic": list(self.critic.parameters())}
