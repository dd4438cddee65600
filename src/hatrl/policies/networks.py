"""The networks every policy is built from: the plain :class:`MLP` and the :class:`BatchedMLP` (k MLPs of one
shape on one input), with their one activation table (:data:`ACTIVATIONS`) and their one initialization scheme
(orthogonal, gain ``sqrt 2`` on hidden layers and ``out_gain`` on the output, zero biases, as CleanRL/SB3 PPO),
which ``reset_parameters`` redoes in place.

The numpy twins the engine's fast path runs are in :mod:`hatrl.kernels.nets`.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from itertools import pairwise
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

ACTIVATIONS = {"tanh": torch.tanh, "relu": torch.relu, "elu": F.elu}
"""The activations a network may use, by name: functions, not modules (no per-layer Module dispatch)."""
LOG_2PI = math.log(2 * math.pi)

MAX_WIDTH = 16384
"""The widest hidden layer a policy may ask for (a 16384x16384 layer already holds 1 GiB of float32 weights); a
width of 1e8 was an allocation traceback."""


def check_hidden(hidden: Any, what: str = "hidden layer sizes") -> None:
    """Raise a ValueError unless ``hidden`` is a list of integers in [1, :data:`MAX_WIDTH`]."""
    if (not isinstance(hidden, Sequence) or isinstance(hidden, str)
            or not all(isinstance(h, numbers.Integral) and not isinstance(h, bool) and 1 <= h <= MAX_WIDTH
                       for h in hidden)):
        raise ValueError(f"{what} must be a list of integers from 1 to {MAX_WIDTH} like [64, 64], got {hidden!r}")


def check_activation(activation: Any) -> None:
    """Raise a ValueError unless ``activation`` names one of :data:`ACTIVATIONS`."""
    if not isinstance(activation, str) or activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")


def _orthogonal_gain(last: bool, out_gain: float | None) -> float:
    """The scheme's gain of a layer: ``out_gain`` for the output layer, ``sqrt 2`` for hidden ones (and for every
    layer of a trunk, ``out_gain=None``)."""
    return out_gain if (last and out_gain is not None) else math.sqrt(2)


class MLP(nn.Module):
    """Linear layers with an activation between them, run functionally in one module call: ``[B, in] -> [B, out]``.

    Equivalent to an ``nn.Sequential`` of ``Linear``/activation modules, but the rollout calls the policy once per
    env step, where ``nn.Module.__call__`` dispatch per layer costs as much as the tiny matmuls themselves. Its numpy
    twin is :class:`hatrl.kernels.nets.NumpyMLP`.

    ``sizes``: ``[in, hidden..., out]``. ``out_gain=None`` makes a trunk: every layer is hidden (gain ``sqrt 2``)
    and the last one is followed by the activation too. :attr:`out_dim` is ``sizes[-1]`` (the input size of an
    MLP without layers, which passes its input through).
    """

    def __init__(self, sizes: Sequence[int], activation: str, out_gain: float | None) -> None:
        super().__init__()
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in pairwise(sizes))
        self.act = ACTIVATIONS[activation]
        self.out_gain = out_gain
        self.activate_last = out_gain is None  # a trunk ends with its activation
        self.out_dim = int(sizes[-1])
        self.reset_parameters()

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """(Re-)initialize in place with the scheme of the module docstring, so optimizers keep pointing at the
        same tensors; ``generator`` makes it reproducible without touching the global RNG (``None``: the global
        RNG, as at construction)."""
        n = len(self.layers)
        with torch.no_grad():
            for i, lin in enumerate(self.layers):
                nn.init.orthogonal_(lin.weight, _orthogonal_gain(i == n - 1, self.out_gain), generator=generator)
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


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int | None, activation: str = "tanh",
        out_gain: float = 1.0) -> MLP:
    """An :class:`MLP` ``in_dim -> hidden... -> out_dim``, checked; ``out_dim=None`` ends with the last hidden
    activation (a trunk)."""
    check_activation(activation)
    check_hidden(hidden)
    sizes = [in_dim, *hidden] + ([] if out_dim is None else [out_dim])
    return MLP(sizes, activation, None if out_dim is None else out_gain)


class BatchedMLP(nn.Module):
    """k MLPs of one shape on one shared input, computed together: one GEMM or ``bmm`` per layer over all k
    members instead of a Python loop over k networks (``benchmarks/results/batched_primitives.md``).

    Parameters: ``weights[l]`` and ``biases[l]`` (``[k, 1, out]``) per layer ``l``; every weight but the first is
    ``[k, in, out]``. The first layer's weight is ``[k, in, out]`` too, or, with ``fused_first_layer``, ``[in, k,
    out]``: the first layer is then one ``[B, in] @ [in, k*out]`` GEMM on a free view (a ``[k, in, out]`` layout
    would need a transpose copy per call, which at the MCP primitives' sizes costs more than the matmul itself).
    Member ``i``'s weight ``[in, out]`` in layer ``l`` is :meth:`layer_weight`, its bias ``biases[l][i, 0]``.

    Initialization per member is :class:`MLP`'s (orthogonal, gain ``sqrt 2`` on hidden layers, ``out_gain`` on
    the output, zero biases), drawn layer by layer, member by member.

    Two outputs, one a view of the other's computation: :meth:`forward` ``[k, B, out]`` and
    :meth:`forward_feature_major` ``[k, out, B]``; each layout computes natively the one that suits it
    (``[k, B, out]`` by default, ``[k, out, B]`` when fused).
    """

    def __init__(self, k: int, in_dim: int, hidden: Sequence[int], out_dim: int, activation: str = "tanh",
                 out_gain: float = 1.0, *, fused_first_layer: bool = False) -> None:
        super().__init__()
        check_activation(activation)
        check_hidden(hidden)
        dims = [in_dim, *hidden, out_dim]
        self.k, self.out_gain, self.fused_first_layer = k, out_gain, fused_first_layer
        first = (in_dim, k, dims[1]) if fused_first_layer else (k, in_dim, dims[1])
        shapes = [first] + [(k, a, b) for a, b in pairwise(dims[1:])]
        self.weights = nn.ParameterList(nn.Parameter(torch.empty(shape)) for shape in shapes)
        self.biases = nn.ParameterList(nn.Parameter(torch.zeros(k, 1, b)) for b in dims[1:])
        self.act = ACTIVATIONS[activation]
        self.reset_parameters()

    def layer_weight(self, layer: int, i: int) -> Tensor:
        """Member ``i``'s weight ``[in, out]`` in ``layer`` (a view)."""
        w = self.weights[layer]
        return w[:, i] if (layer == 0 and self.fused_first_layer) else w[i]

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """(Re-)initialize in place, as :meth:`MLP.reset_parameters`."""
        n = len(self.weights)
        with torch.no_grad():
            for layer in range(n):
                gain = _orthogonal_gain(layer == n - 1, self.out_gain)
                for i in range(self.k):  # init only, not the hot path
                    w = torch.empty_like(self.layer_weight(layer, i))  # a fused layer's member is not contiguous
                    self.layer_weight(layer, i).copy_(nn.init.orthogonal_(w, gain, generator=generator))
                self.biases[layer].zero_()

    def forward(self, x: Tensor) -> Tensor:
        """``x [B, in] -> [k, B, out]`` (with ``fused_first_layer``, a view of :meth:`forward_feature_major`)."""
        if self.fused_first_layer:
            return self.forward_feature_major(x).transpose(1, 2)
        h = torch.matmul(x, self.weights[0]) + self.biases[0]  # [B, in] @ [k, in, out] broadcasts to [k, B, out]
        for layer in range(1, len(self.weights)):  # (slicing a ParameterList would build a Module per call)
            h = torch.baddbmm(self.biases[layer], self.act(h), self.weights[layer])
        return h

    def _members(self) -> tuple[list[tuple[Tensor, ...]], list[tuple[Tensor, ...]]]:
        """Every layer's weights and biases split into their k members (one ``unbind`` per parameter: its
        backward stacks the members' gradients once, where a ``select`` per member would zero-fill a whole
        parameter-sized gradient for each)."""
        ws = list(self.weights._parameters.values())  # plain dict access (ParameterList indexing costs ~5 us)
        bs = list(self.biases._parameters.values())
        first = ws[0].unbind(1) if self.fused_first_layer else ws[0].unbind(0)
        return [first, *(w.unbind(0) for w in ws[1:])], [b.unbind(0) for b in bs]

    def _member_forward(self, x: Tensor, weights: list[Tensor], biases: list[Tensor]) -> Tensor:
        h = torch.addmm(biases[0], x, weights[0])
        for w, b in zip(weights[1:], biases[1:], strict=True):
            h = torch.addmm(b, self.act(h), w)
        return h

    def forward_rows(self, x: Tensor, index: Tensor) -> Tensor:
        """Member ``index[b]`` on row ``b``: ``x [B, in]``, ``index [B]`` (long, in ``[0, k)``) ``-> [B, out]``.

        What ``self(x)[index, arange(B)]`` computes, without the other ``k - 1`` members' arithmetic: the rows are
        grouped by member and each group goes through its member's layers (only the members present run). For the
        option-critic and MLSH policies, which need one option's (sub-policy's) output per row: with k = 4 they
        computed 4 networks where they use 1. Equal to the gathered full forward to float32 rounding (a
        different GEMM shape rounds differently in the last bits), gradients included.
        """
        B = x.shape[0]
        counts = torch.bincount(index, minlength=self.k).tolist()
        present = [i for i, c in enumerate(counts) if c]
        ws, bs = self._members()
        if len(present) == 1:
            i = present[0]
            return self._member_forward(x, [w[i] for w in ws], [b[i] for b in bs])
        order = torch.argsort(index, stable=True)
        parts = torch.split(x[order], counts)
        y = torch.cat([self._member_forward(parts[i], [w[i] for w in ws], [b[i] for b in bs]) for i in present])
        inverse = torch.empty_like(order)
        inverse[order] = torch.arange(B)
        return y[inverse]

    def forward_feature_major(self, x: Tensor) -> Tensor:
        """``x [B, in] -> [k, out, B]`` (without ``fused_first_layer``, a view of :meth:`forward`).

        Fused, every layer computes ``W^T h^T``, so the batch is the contiguous dim. The GEMMs read the stored
        weights and biases through transposed views (BLAS takes the transposes as flags, no copy). The result suits
        a reduction over ``k`` that broadcasts over pairs (the composite, the pairwise KLs): with ``[k, A, B]``
        their innermost contiguous run is ``A * B`` long, not ``A``.
        """
        if not self.fused_first_layer:
            return self.forward(x).transpose(1, 2)
        w0, b0 = self.weights[0], self.biases[0]
        d_in, k, d_out = w0.shape
        # One addmm: bias [k, 1, out] and weight [in, k, out] flatten k-major alike, as free views.
        h = torch.addmm(b0.view(k * d_out, 1), w0.view(d_in, k * d_out).t(), x.t()).view(k, d_out, -1)
        for layer in range(1, len(self.weights)):
            w, b = self.weights[layer], self.biases[layer]
            h = torch.baddbmm(b.transpose(1, 2), w.transpose(1, 2), self.act(h))
        return h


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
