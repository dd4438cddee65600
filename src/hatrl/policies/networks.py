"""Small network builders shared by the policies."""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}
_ACT_FN = {"tanh": torch.tanh, "relu": torch.relu, "elu": F.elu}
LOG_2PI = math.log(2 * math.pi)


def _np_elu(x: np.ndarray) -> np.ndarray:
    return np.where(x > 0, x, np.expm1(np.minimum(x, 0.0)))


NUMPY_ACTIVATIONS = {torch.tanh: np.tanh, torch.relu: lambda x: np.maximum(x, 0.0, out=x), F.elu: _np_elu}
"""The numpy twin of each torch activation, for the batch-1 inference paths (``forward_numpy``)."""

NUMPY_ACTIVATION_GRADS: dict[Callable, Callable[[np.ndarray], np.ndarray]] = {
    torch.tanh: lambda y: 1.0 - y * y,
    torch.relu: lambda y: y > 0,
    F.elu: lambda y: np.where(y > 0, np.float32(1.0), y + np.float32(1.0)),
}
"""Each activation's derivative from its **output** ``y`` (tanh' = 1 - y^2, relu' = [y > 0], elu' = y + 1 below 0),
as torch's backward computes them, for :meth:`MLP.backward_numpy`."""


class MLP(nn.Module):
    """Linear layers with an activation between them, run functionally in one module call.

    Equivalent to an ``nn.Sequential`` of ``Linear``/activation modules, but the rollout calls the policy once per
    env step, where ``nn.Module.__call__`` dispatch per layer costs as much as the tiny matmuls themselves.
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

    def forward_numpy(self, x: np.ndarray) -> np.ndarray:
        """The same function in numpy on float32 ``[B, in]``, for inference (no autograd).

        At batch 1 (the rollout with one env) a torch op costs ~4 us of dispatch and a numpy op ~1 us, so the
        rollout runs the policy through this (``~25`` instead of ``~70`` us per env step for a 64x64 actor and
        critic). The arrays are views of the parameters' storage, so they follow every in-place update (Adam,
        ``load_state_dict``, re-initialization); they are rebuilt if a parameter gets new storage. The result
        agrees with :meth:`forward` to float32 rounding (a different GEMM kernel), not bit for bit.
        """
        views = self._views()
        act = NUMPY_ACTIVATIONS[self.act]
        n = len(views)
        for i, (w_t, b) in enumerate(views):
            x = x @ w_t
            x += b
            if i < n - 1 or self.activate_last:
                x = act(x)
        return x

    def forward_keep_numpy(self, x: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """:meth:`forward_numpy` that also returns each layer's input (what :meth:`backward_numpy` needs)."""
        views = self._views()
        act = NUMPY_ACTIVATIONS[self.act]
        n = len(views)
        inputs = []
        for i, (w_t, b) in enumerate(views):
            inputs.append(x)
            x = x @ w_t
            x += b
            if i < n - 1 or self.activate_last:
                x = act(x)
        return x, inputs

    def backward_numpy(self, inputs: list[np.ndarray], out: np.ndarray, grad_out: np.ndarray,
                       grads: dict[nn.Parameter, np.ndarray]) -> None:
        """Backpropagate ``grad_out`` = d loss / d ``out`` ``[B, out]`` through the pass that
        :meth:`forward_keep_numpy` returned ``(out, inputs)`` for, writing d loss / d weight and d loss / d bias
        of every layer into ``grads[parameter]`` (float32 arrays of the parameters' shapes, overwritten).

        The same products as autograd's backward of :meth:`forward` (equal to float32 rounding, tested), at
        ~1 us per numpy op instead of ~10 us per autograd node: the flat policy's PPO minibatch step runs this
        (:meth:`hatrl.policies.gaussian.GaussianPolicy.loss_grads_numpy`)."""
        views = self._views()
        layers = list(self.layers._modules.values())
        d_act = NUMPY_ACTIVATION_GRADS[self.act]
        n = len(views)
        g = grad_out
        for i in range(n - 1, -1, -1):
            if i < n - 1 or self.activate_last:
                g = g * d_act(inputs[i + 1] if i < n - 1 else out)
            p = layers[i]._parameters
            np.matmul(g.T, inputs[i], out=grads[p["weight"]])
            np.sum(g, axis=0, out=grads[p["bias"]])
            if i > 0:
                g = g @ views[i][0].T

    def _views(self) -> list[tuple[np.ndarray, np.ndarray]]:
        # Valid while the layers hold the same Parameter objects (a re-assigned layer weight is a new one) and the
        # first weight keeps its storage (``Module.to``/``float`` and friends swap every parameter's at once).
        # ``data_ptr`` per parameter would cost more than the matmuls it guards at batch 1.
        layers = list(self.layers._modules.values())
        if not layers:
            return []
        params = [q for lin in layers for q in (lin._parameters["weight"], lin._parameters["bias"])]
        cache = self.__dict__.get("_np_cache")
        if (cache is not None and len(cache[0]) == len(params)
                and all(a is b for a, b in zip(cache[0], params, strict=True)) and params[0].data_ptr() == cache[1]):
            return cache[2]
        views = [(params[i].detach().numpy().T, params[i + 1].detach().numpy()) for i in range(0, len(params), 2)]
        self.__dict__["_np_cache"] = (params, params[0].data_ptr(), views)
        return views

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


class SideBySideNumpy:
    """Several MLPs that read the same input, run in numpy as **one** MLP whose layers are theirs side by side
    (the first layers concatenated, deeper ones block-diagonal), for batch-1 inference.

    The flat policy's actor and critic are two 64x64 MLPs on the same observation; at batch 1 each numpy call
    costs ~1 us of overhead whatever its size, so one pass through [in, 128] -> [128, 128] -> [128, A + 1] costs
    about half of two passes (and the 128x128 block-diagonal product wastes only ~8k multiply-adds). The fused
    weights are copies, rebuilt when any parameter changed: a parameter is replaced, gets new storage, or is
    written in place (its version counter moves: ``load_state_dict``, re-initialization and optimizers do;
    fused Adam does not as of torch 2.13, so :func:`hatrl.algos.kernels.adam_step` bumps it). The output is
    ``[B, sum of out dims]``, the MLPs' outputs side by side; it agrees with their ``forward`` to float32
    rounding (the zero blocks add exact zeros, but the GEMM kernel differs).

    The MLPs must have the same depth, input size, activation and last-layer activation. ``derive`` computes
    constants from numpy copies of the extra ``tensors`` (e.g. a state-independent log-std) whenever the cache is
    rebuilt; :attr:`derived` holds its result."""

    def __init__(self, mlps: Sequence[MLP], tensors: Sequence[Tensor] = (),
                 derive: Callable[[list[np.ndarray]], Any] | None = None) -> None:
        self.mlps, self.tensors, self.derive = list(mlps), list(tensors), derive
        depth = {len(m.layers) for m in self.mlps}
        if len(depth) != 1 or len({m.act for m in self.mlps}) != 1 or len({m.activate_last for m in self.mlps}) != 1 \
                or len({m.layers[0].in_features for m in self.mlps}) != 1:
            raise ValueError("SideBySideNumpy needs MLPs of one depth, input size and activation")
        self.act = NUMPY_ACTIVATIONS[self.mlps[0].act]
        self.activate_last = self.mlps[0].activate_last
        # where each parameter lives (its module's parameter dict and name): a replaced Parameter is seen there
        self._slots = [(lin._parameters, name) for m in self.mlps for lin in m.layers._modules.values()
                       for name in ("weight", "bias")]
        self._cached: list[Tensor] = []
        self._versions: list[int] = []
        self._ptr = 0
        self._plan: list[tuple[np.ndarray, np.ndarray]] = []
        self.derived: Any = None

    def _valid(self) -> bool:
        cached = self._cached
        if not cached or cached[0].data_ptr() != self._ptr:
            return False
        for (d, name), q in zip(self._slots, cached, strict=False):
            if d[name] is not q:
                return False
        return [q._version for q in cached] == self._versions

    def _rebuild(self) -> None:
        plan = []
        for layer in range(len(self.mlps[0].layers)):
            ws = [m.layers[layer].weight.detach().numpy() for m in self.mlps]  # [out_i, in_i]
            bs = [m.layers[layer].bias.detach().numpy() for m in self.mlps]
            if layer == 0:
                w_t = np.ascontiguousarray(np.concatenate(ws, axis=0).T)
            else:
                w_t = np.zeros((sum(w.shape[1] for w in ws), sum(w.shape[0] for w in ws)), np.float32)
                r = c = 0
                for w in ws:
                    w_t[r:r + w.shape[1], c:c + w.shape[0]] = w.T
                    r, c = r + w.shape[1], c + w.shape[0]
            plan.append((w_t, np.concatenate(bs).astype(np.float32)))
        self._plan = plan
        self.derived = self.derive([t.detach().numpy().copy() for t in self.tensors]) if self.derive else None
        self._cached = [d[name] for d, name in self._slots] + self.tensors
        self._versions = [q._version for q in self._cached]
        self._ptr = self._cached[0].data_ptr()

    def __call__(self, x: np.ndarray) -> np.ndarray:
        if not self._valid():
            self._rebuild()
        act, plan = self.act, self._plan
        last = len(plan) - 1
        for i, (w_t, b) in enumerate(plan):
            x = x @ w_t
            x += b
            if i < last or self.activate_last:
                x = act(x)
        return x


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int | None, activation: str = "tanh",
        out_gain: float = 1.0) -> MLP:
    """An MLP with orthogonal init (gain sqrt(2) on hidden layers, ``out_gain`` on the output), as in
    CleanRL/SB3 PPO. ``out_dim=None`` ends with the last hidden activation (a trunk)."""
    if not isinstance(activation, str) or activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
    if (not isinstance(hidden, Sequence) or isinstance(hidden, str)
            or not all(isinstance(h, numbers.Integral) and not isinstance(h, bool) and h >= 1 for h in hidden)):
        raise ValueError(f"hidden layer sizes must be a list of positive integers like [64, 64], got {hidden!r}")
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
