"""The flat Gaussian policy: the Scratch and Finetune baselines, and the policy of plain PPO."""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor, nn

from hatrl.policies.base import Obs, Policy, PolicyEval, PolicyStep
from hatrl.policies.networks import LOG_2PI, diag_gaussian_entropy, diag_gaussian_log_prob, flat_obs, mlp


def obs_dim_and_keys(space: gym.Space) -> tuple[int, list[str] | None]:
    """Flat input size of a Box or Dict(Box...) space and the Dict keys in concatenation order."""
    if isinstance(space, gym.spaces.Dict):
        keys = list(space.spaces)
        return sum(int(np.prod(space[k].shape)) for k in keys), keys
    if isinstance(space, gym.spaces.Box):
        return int(np.prod(space.shape)), None
    raise TypeError(f"observation space {space} is not a Box or a Dict of Boxes")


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

    def evaluate(self, obs: Obs, actions: Tensor, extras: dict[str, Tensor]) -> PolicyEval:
        x, mean, log_std = self._dist(obs)
        return PolicyEval(diag_gaussian_log_prob(actions, mean, log_std), diag_gaussian_entropy(log_std),
                          self.critic(x).squeeze(-1))

    def value(self, obs: Obs, state: dict[str, Tensor]) -> Tensor:
        return self.critic(flat_obs(obs, self.obs_keys)).squeeze(-1)

    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        return {"actor": [*self.mean_net.parameters(), self.log_std], "critic": list(self.critic.parameters())}
