"""The networks of :mod:`hatrl.policies.networks` in numpy: forward passes for inference, and forward passes that
keep what their closed-form backward needs.

Why numpy: at the rollout's batch of a few states and the update's minibatch of 32-64, a torch op costs ~4 us of
dispatch and an autograd node ~10 us more, a numpy op ~1 us; the arithmetic of these small layers is less than
either. Every function here computes the same function as the module's ``forward`` (and its backward the same
products as autograd's), equal to float32 rounding (a different GEMM kernel), not bit for bit
(``tests/test_fast_paths.py``).

The numpy arrays are views of the parameters' storage, so they follow every in-place update (Adam,
``load_state_dict``, re-initialization); they are rebuilt when a parameter is replaced or gets new storage
(``Module.to``, ``float``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from hatrl.policies.networks import MLP, BatchedMLP


def _np_elu(x: np.ndarray) -> np.ndarray:
    return np.where(x > 0, x, np.expm1(np.minimum(x, 0.0)))


ACTIVATIONS: dict[Callable, Callable[[np.ndarray], np.ndarray]] = {
    torch.tanh: np.tanh, torch.relu: lambda x: np.maximum(x, 0.0, out=x), F.elu: _np_elu}
"""The numpy twin of each torch activation function the networks use (``relu`` writes in place)."""

ACTIVATION_GRADS: dict[Callable, Callable[[np.ndarray], np.ndarray]] = {
    torch.tanh: lambda y: 1.0 - y * y,
    torch.relu: lambda y: y > 0,
    F.elu: lambda y: np.where(y > 0, np.float32(1.0), y + np.float32(1.0)),
}
"""Each activation's derivative from its **output** ``y`` (tanh' = 1 - y^2, relu' = [y > 0], elu' = y + 1 below 0),
as torch's backward computes them."""


class NumpyMLP:
    """An :class:`~hatrl.policies.networks.MLP` in numpy: :meth:`forward`, and :meth:`forward_keep` with
    :meth:`backward` for a closed-form gradient."""

    def __init__(self, net: MLP) -> None:
        self.net = net
        self.act = ACTIVATIONS[net.act]
        self.d_act = ACTIVATION_GRADS[net.act]
        self._cache: tuple[list[Tensor], int, list[tuple[np.ndarray, np.ndarray]]] | None = None

    def views(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """``[(weight^T [in, out], bias [out])]`` per layer, numpy views of the parameters."""
        # Valid while the layers hold the same Parameter objects (a re-assigned layer weight is a new one) and the
        # first weight keeps its storage (``Module.to``/``float`` and friends swap every parameter's at once).
        # ``data_ptr`` per parameter would cost more than the matmuls it guards at batch 1.
        layers = list(self.net.layers._modules.values())
        if not layers:
            return []
        params = [q for lin in layers for q in (lin._parameters["weight"], lin._parameters["bias"])]
        cache = self._cache
        if (cache is not None and len(cache[0]) == len(params)
                and all(a is b for a, b in zip(cache[0], params, strict=True)) and params[0].data_ptr() == cache[1]):
            return cache[2]
        views = [(params[i].detach().numpy().T, params[i + 1].detach().numpy()) for i in range(0, len(params), 2)]
        self._cache = (params, params[0].data_ptr(), views)
        return views

    def forward(self, x: np.ndarray) -> np.ndarray:
        """``x [B, in] -> [B, out]`` float32, as ``MLP.forward`` (the input is not written to)."""
        views = self.views()
        act, n, last = self.act, len(views), self.net.activate_last
        for i, (w_t, b) in enumerate(views):
            x = x @ w_t
            x += b
            if i < n - 1 or last:
                x = act(x)
        return x

    def forward_keep(self, x: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """:meth:`forward` that also returns each layer's input: ``(out, inputs)``, what :meth:`backward` needs."""
        views = self.views()
        act, n, last = self.act, len(views), self.net.activate_last
        inputs = []
        for i, (w_t, b) in enumerate(views):
            inputs.append(x)
            x = x @ w_t
            x += b
            if i < n - 1 or last:
                x = act(x)
        return x, inputs

    def backward(self, inputs: list[np.ndarray], out: np.ndarray, grad_out: np.ndarray,
                 grads: dict[nn.Parameter, np.ndarray], input_grad: bool = False) -> np.ndarray | None:
        """Backpropagate ``grad_out`` = d loss / d ``out`` ``[B, out]`` through the pass :meth:`forward_keep`
        returned ``(out, inputs)`` for, writing d loss / d weight and d loss / d bias of every layer into
        ``grads[parameter]`` (float32 arrays of the parameters' shapes, overwritten). Returns d loss / d input
        ``[B, in]`` when ``input_grad`` (an MLP without layers passes ``grad_out`` through), else None."""
        views = self.views()
        layers = list(self.net.layers._modules.values())
        d_act, n, last = self.d_act, len(views), self.net.activate_last
        g = grad_out
        for i in range(n - 1, -1, -1):
            if i < n - 1 or last:
                g = g * d_act(inputs[i + 1] if i < n - 1 else out)
            p = layers[i]._parameters
            np.matmul(g.T, inputs[i], out=grads[p["weight"]])
            np.sum(g, axis=0, out=grads[p["bias"]])
            if i > 0 or input_grad:
                g = g @ views[i][0].T
        return g if input_grad else None


class NumpyBatchedMLP:
    """A :class:`~hatrl.policies.networks.BatchedMLP` with a fused first layer (the MCP primitives' branches: k
    MLPs on one input) in numpy, primitive-major: ``x [B, in] -> [k, B, out]``."""

    def __init__(self, net: BatchedMLP) -> None:
        if not net.fused_first_layer:
            raise ValueError("NumpyBatchedMLP reads a BatchedMLP built with fused_first_layer=True")
        self.net = net
        self.act = ACTIVATIONS[net.act]
        self.d_act = ACTIVATION_GRADS[net.act]

    def _views(self) -> list[tuple[np.ndarray, np.ndarray]]:
        return [(w.detach().numpy(), b.detach().numpy()) for w, b in zip(self.net.weights, self.net.biases,
                                                                          strict=True)]

    def forward(self, x: np.ndarray) -> np.ndarray:
        """``x [B, in] -> [k, B, out]`` float32."""
        return self.forward_keep(x)[0]

    def forward_keep(self, x: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """``(out [k, B, out], inputs)``: the first layer's input ``[B, in]``, then every later layer's
        ``[k, B, in]`` (after the activation)."""
        views = self._views()
        w0, b0 = views[0]
        d_in, k, d_out = w0.shape
        h = (x @ w0.reshape(d_in, k * d_out) + b0.reshape(k * d_out)).reshape(-1, k, d_out).transpose(1, 0, 2)
        inputs = [x]
        for w, b in views[1:]:
            a = self.act(h)
            inputs.append(a)
            h = a @ w + b  # [k, B, in] @ [k, in, out] + [k, 1, out]
        return h, inputs

    def backward(self, inputs: list[np.ndarray], grad_out: np.ndarray, grads: dict[nn.Parameter, np.ndarray],
                 input_grad: bool = True) -> np.ndarray | None:
        """Backpropagate ``grad_out`` = d loss / d out ``[k, B, out]``; writes every weight's and bias's
        gradient into ``grads`` and returns d loss / d x ``[B, in]`` when ``input_grad``."""
        views = self._views()
        params = list(zip(self.net.weights, self.net.biases, strict=True))
        g = grad_out
        for layer in range(len(views) - 1, 0, -1):
            w, _ = views[layer]
            a = inputs[layer]
            wq, bq = params[layer]
            np.matmul(a.transpose(0, 2, 1), g, out=grads[wq])
            np.sum(g, axis=1, keepdims=True, out=grads[bq])
            g = (g @ w.transpose(0, 2, 1)) * self.d_act(a)
        w0, _ = views[0]
        d_in, k, d_out = w0.shape
        g2 = np.ascontiguousarray(g.transpose(1, 0, 2)).reshape(-1, k * d_out)  # [B, k * out], k-major
        wq, bq = params[0]
        np.matmul(inputs[0].T, g2, out=grads[wq].reshape(d_in, k * d_out))
        np.sum(g2, axis=0, out=grads[bq].reshape(k * d_out))
        return g2 @ w0.reshape(d_in, k * d_out).T if input_grad else None


class SideBySideNumpy:
    """Several MLPs that read the same input, run in numpy as **one** MLP whose layers are theirs side by side
    (the first layers concatenated, deeper ones block-diagonal), for batch-1 inference.

    The flat policy's actor and critic are two 64x64 MLPs on the same observation; at batch 1 each numpy call
    costs ~1 us of overhead whatever its size, so one pass through [in, 128] -> [128, 128] -> [128, A + 1] costs
    about half of two passes (and the 128x128 block-diagonal product wastes only ~8k multiply-adds). The fused
    weights are copies, rebuilt when any parameter changed: a parameter is replaced, gets new storage, or is
    written in place (its version counter moves: ``load_state_dict``, re-initialization and optimizers do;
    fused Adam does not as of torch 2.13, so :func:`hatrl.kernels.optim.adam_step` bumps it). The output is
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
        self.act = ACTIVATIONS[self.mlps[0].act]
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
