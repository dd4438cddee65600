"""Small network builders shared by the policies."""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}
_ACT_FN = {"tanh": torch.tanh, "relu": torch.relu, "elu": F.elu}
LOG_2PI = math.log(2 * math.pi)


class MLP(nn.Module):
    """Linear layers with an activation between them, run functionally in one module call.

    Equivalent to an ``nn.Sequential`` of ``Linear``/activation modules, but the rollout calls the policy once per
    env step, where ``nn.Module.__call__`` dispatch per layer costs as much as the tiny matmuls themselves. Its numpy
    twin is :class:`hatrl.kernels.nets.NumpyMLP`.
    """

    def __init__(self, sizes: Sequence[int], activation: str, out_gain: float | None) -> None:
        super().__init__()
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:], strict=False))
        self.act = _ACT_FN[activation]
        self.activate_last = out_gain is None  # a trunk ends with its activation
        n = len(self.layers)
        for i, lin in enumerate(self.layers):
            last = i == n - 1
            nn.init.orthogonal_(lin.weight, math.sqrt(2) if (not last or out_gain is None) else out_gain)
            nn.init.zeros_(lin.bias)

    def forward(self, x: Tensor) -> Tensor:
        layers = self.layers._modules.values()  # plain dict access: Module.__getattr__ costs ~1 us per lookup
        n = len(layers)
        act = self.act
        for i, lin in enumerate(layers):
            p = lin._parameters
            x = F.linear(x, p["weight"], p["bias"])
            if i < n - 1 or self.activate_last:
                x = act(x)
        return x


MAX_WIDTH = 16384
"""The widest hidden layer a policy may ask for (a 16384x16384 layer already holds 1 GiB of float32 weights); a
width of 1e8 was an allocation traceback."""


def check_hidden(hidden: Any, what: str = "hidden layer sizes") -> None:
    """Raise a ValueError unless ``hidden`` is a list of integers in [1, :data:`MAX_WIDTH`]."""
    if (not isinstance(hidden, Sequence) or isinstance(hidden, str)
            or not all(isinstance(h, numbers.Integral) and not isinstance(h, bool) and 1 <= h <= MAX_WIDTH
                       for h in hidden)):
        raise ValueError(f"{what} must be a list of integers from 1 to {MAX_WIDTH} like [64, 64], got {hidden!r}")


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int | None, activation: str = "tanh",
        out_gain: float = 1.0) -> MLP:
    """An MLP with orthogonal init (gain sqrt(2) on hidden layers, ``out_gain`` on the output), as in
    CleanRL/SB3 PPO. ``out_dim=None`` ends with the last hidden activation (a trunk)."""
    if not isinstance(activation, str) or activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
    check_hidden(hidden)
    sizes = [in_dim, *hidden] + ([] if out_dim is None else [out_dim])
    return MLP(sizes, activation, None if out_dim is None else out_gain)


def flat_obs(obs: Tensor | dict[str, Tensor], keys: Sequence[str] | None) -> Tensor:
    """Concatenate a Dict observation's ``keys`` (in the given order) into ``[B, D]``; Box obs pass through."""
    if isinstance(obs, dict):
        assert keys is not None
        return torch.cat([obs[k] for k in keys], dim=-1)
    return obs


def diag_gaussian_log_prob(x: Tensor, mean: Tensor, log_std: Tensor) -> Tensor:
    """Log density of a diagonal Gaussian, summed over the last dim: ``[..., A] -> [...]``."""
    z = (x - mean) * torch.exp(-log_std)
    return -(0.5 * z.pow(2) + log_std).sum(-1) - 0.5 * LOG_2PI * x.shape[-1]


def diag_gaussian_entropy(log_std: Tensor) -> Tensor:
    """Entropy of a diagonal Gaussian, summed over the last dim."""
    return (log_std + 0.5 * (1.0 + LOG_2PI)).sum(-1)
