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
        self._cache: tuple[list[int], int, list[tuple[np.ndarray, np.ndarray]], list[Tensor]] | None = None

    def views(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """``[(weight^T [in, out], bias [out])]`` per layer, numpy views of the parameters."""
        # Valid while the layers hold the same Parameter objects (a re-assigned layer weight is a new one) and the
        # first weight keeps its storage (``Module.to``/``float`` and friends swap every parameter's at once).
        # ``data_ptr`` per parameter would cost more than the matmuls it guards at batch 1.
        layers = list(self.net.layers._modules.values())
        if not layers:
            return []
        params = [q for lin in layers for q in (lin._parameters["weight"], lin._parameters["bias"])]
        ids = list(map(id, params))  # compared as one list of ints: a generator of `is` costs ~10 us at batch 1
        cache = self._cache
        if cache is not None and cache[0] == ids and params[0].data_ptr() == cache[1]:
            return cache[2]
        views = [(params[i].detach().numpy().T, params[i + 1].detach().numpy()) for i in range(0, len(params), 2)]
        self._cache = (ids, params[0].data_ptr(), views, params)  # the parameters kept: their ids stay theirs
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


class NumpyBatchedRows:
    """:meth:`BatchedMLP.forward_rows <hatrl.policies.networks.BatchedMLP.forward_rows>` in numpy: row ``b`` through
    member ``index[b]`` only, ``x [B, in] -> [B, out]`` (either first-layer layout), with :meth:`forward_keep` and
    :meth:`backward` for a closed-form gradient. The rows are grouped by member; a member no row uses costs
    nothing (its gradient is written as zeros). Its numpy views follow in-place updates and are rebuilt when a
    parameter is replaced or the first one gets new storage (``Module.to``, ``float``), as :meth:`NumpyMLP.views`;
    a later parameter's ``.data`` re-assigned alone is not seen (nothing in hatrl does that)."""

    def __init__(self, net: BatchedMLP) -> None:
        self.net = net
        self.act = ACTIVATIONS[net.act]
        self.d_act = ACTIVATION_GRADS[net.act]
        self._cache: tuple[list[int], int, list[list[tuple[np.ndarray, np.ndarray]]], list[Tensor]] | None = None

    def _members(self) -> list[list[tuple[np.ndarray, np.ndarray]]]:
        """Per member, ``[(w [in, out], b [1, out])]`` per layer: numpy views of the parameters, kept while the
        net holds the same parameters with the same storage (as :meth:`NumpyMLP.views`)."""
        net = self.net
        params = [*net.weights._parameters.values(), *net.biases._parameters.values()]
        ids = list(map(id, params))
        cache = self._cache
        if cache is None or cache[0] != ids or params[0].data_ptr() != cache[1]:
            n = len(params) // 2
            ws = [q.detach().numpy() for q in params[:n]]
            bs = [q.detach().numpy() for q in params[n:]]
            members = [[(w[:, j] if (layer == 0 and net.fused_first_layer) else w[j], b[j])
                        for layer, (w, b) in enumerate(zip(ws, bs, strict=True))] for j in range(net.k)]
            cache = self._cache = (ids, params[0].data_ptr(), members, params)  # kept: their ids stay theirs
        return cache[2]

    def _groups(self, index: np.ndarray) -> list[tuple[int, np.ndarray | None]]:
        """``[(member, rows)]`` of the members present (rows None: every row)."""
        if index.shape[0] == 1:
            return [(int(index[0]), None)]
        present = np.flatnonzero(np.bincount(index, minlength=self.net.k))
        if present.shape[0] == 1:
            return [(int(present[0]), None)]
        return [(int(i), np.flatnonzero(index == i)) for i in present]

    def _chain(self, x: np.ndarray, layers: list[tuple[np.ndarray, np.ndarray]],
               keep: list[np.ndarray] | None) -> np.ndarray:
        n = len(layers)
        for j, (w, b) in enumerate(layers):
            if keep is not None:
                keep.append(x)
            x = x @ w
            x += b
            if j < n - 1:
                x = self.act(x)
        return x

    def forward(self, x: np.ndarray, index: np.ndarray) -> np.ndarray:
        """``[B, out]`` float32 (``index`` ``[B]`` integers in ``[0, k)``)."""
        return self.forward_keep(x, index, keep=False)[0]

    def forward_keep(self, x: np.ndarray, index: np.ndarray, keep: bool = True) -> tuple[np.ndarray, list]:
        """``(out [B, out], groups)``: per member present, ``(member, rows, layer inputs)`` for :meth:`backward`."""
        groups = self._groups(index)
        members = self._members()
        if len(groups) == 1 and groups[0][1] is None:
            inputs: list[np.ndarray] = []
            out = self._chain(x, members[groups[0][0]], inputs if keep else None)
            return out, [(groups[0][0], None, inputs)]
        out = None
        kept = []
        for i, rows in groups:
            inputs = []
            y = self._chain(x[rows], members[i], inputs if keep else None)
            if out is None:
                out = np.empty((x.shape[0], y.shape[1]), np.float32)
            out[rows] = y
            kept.append((i, rows, inputs))
        return out, kept

    def backward(self, kept: list, grad_out: np.ndarray, grads: dict[nn.Parameter, np.ndarray]) -> None:
        """Backpropagate ``grad_out`` = d loss / d out ``[B, out]`` of the pass :meth:`forward_keep` returned
        ``kept`` for, writing every weight's and bias's gradient into ``grads`` (overwritten; zero for the
        members no row used). The input gets no gradient (the observation)."""
        net = self.net
        params = list(zip(net.weights._parameters.values(), net.biases._parameters.values(), strict=True))
        fused = net.fused_first_layer
        used = {i for i, _, _ in kept}
        for layer, (wq, bq) in enumerate(params):
            for i in range(net.k):
                if i not in used:
                    (grads[wq][:, i] if (layer == 0 and fused) else grads[wq][i])[...] = 0.0
                    grads[bq][i] = 0.0
        n = len(params)
        members = self._members()
        for i, rows, inputs in kept:
            layers = members[i]
            g = grad_out if rows is None else grad_out[rows]
            for layer in range(n - 1, -1, -1):
                if layer < n - 1:
                    g = g * self.d_act(inputs[layer + 1])
                wq, bq = params[layer]
                gw = grads[wq][:, i] if (layer == 0 and fused) else grads[wq][i]
                if gw.flags.c_contiguous:
                    np.matmul(inputs[layer].T, g, out=gw)
                else:  # a fused first layer's member [in, out] is a strided view of [in, k, out]
                    gw[...] = inputs[layer].T @ g
                np.sum(g, axis=0, keepdims=True, out=grads[bq][i])
                if layer > 0:
                    g = g @ layers[layer][0].T


STACK_MIN_WIDTH = 128
"""Deeper layers of :class:`SideBySideNumpy` whose blocks share one shape at least this wide run as one stacked
``[n, in, out]`` product, narrower ones as one block-diagonal GEMM. At batch 1 a product is memory-bound: the
block-diagonal matrix reads ``n`` times the stacked one's weights (three 256x256 blocks: 2.4 MB against 0.8 MB),
while a stacked product costs a few microseconds more of dispatch, which only pays from about this width
(``benchmarks/results/rollout_cost.md``)."""


class Chain:
    """A stack of linear layers ``x -> act(x @ w_t + b) -> ... -> x @ w_t + b`` read from modules' parameters: an
    :class:`~hatrl.policies.networks.MLP`, or MLPs composed, optionally ending in a
    :class:`~hatrl.policies.networks.BatchedMLP` of one fused layer (k heads on one input, ``[in, k * out]``,
    k-major as :class:`NumpyBatchedMLP`'s first layer). What :class:`SideBySideNumpy` fuses."""

    def __init__(self, *nets: MLP | BatchedMLP) -> None:
        self.slots: list[tuple[dict, str, bool]] = []  # (a module's parameter dict, name, is a fused [in, k, out])
        self.activate: list[bool] = []
        self.act: Callable | None = None
        for j, net in enumerate(nets):
            last_net = j == len(nets) - 1
            if isinstance(net, BatchedMLP):
                if not (net.fused_first_layer and len(net.weights) == 1 and last_net):
                    raise ValueError("a Chain ends in a BatchedMLP of one fused layer, or has none")
                self.slots += [(net.weights._parameters, "0", True), (net.biases._parameters, "0", True)]
                self.activate.append(False)
                continue
            layers = list(net.layers._modules.values())
            if layers and self.act not in (None, net.act):
                raise ValueError("a Chain's MLPs share one activation")
            self.act = net.act if layers else self.act
            for i, lin in enumerate(layers):
                self.slots += [(lin._parameters, "weight", False), (lin._parameters, "bias", False)]
                self.activate.append(i < len(layers) - 1 or net.activate_last)
        if not self.activate:
            raise ValueError("a Chain needs at least one layer")

    def params(self) -> list[Tensor]:
        return [d[name] for d, name, _ in self.slots]

    def arrays(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """``[(w_t [in, out], b [out])]`` per layer: numpy views of the parameters."""
        out = []
        for (dw, nw, fused), (db, nb, _) in zip(self.slots[::2], self.slots[1::2], strict=True):
            w, b = dw[nw].detach().numpy(), db[nb].detach().numpy()
            out.append((w.reshape(w.shape[0], -1), b.reshape(-1)) if fused else (w.T, b))
        return out


class SideBySideNumpy:
    """Several networks run in numpy as **one** network whose layers are theirs side by side (the first layers
    concatenated, deeper ones block-diagonal or stacked), for batch-1 inference.

    At batch 1 each numpy call costs ~1 us of overhead whatever its size, so one pass through the fused layers
    costs about what one network's pass does: the flat policy's actor and critic are two MLPs on the same
    observation, the composite's primitives, gating and critic three (:class:`Chain`). A deeper layer whose blocks
    share one shape at least :data:`STACK_MIN_WIDTH` wide is one stacked ``[n, in, out]`` product; otherwise one
    block-diagonal GEMM (the zero blocks add exact zeros). ``columns``: which columns of the common input each
    network reads (a slice per network; None: all of them, the default), so networks reading a part of the input
    (the primitives read the state, the gating and the critic the state and the goal) share the first GEMM.

    The fused weights are copies, rebuilt when any parameter changed: a parameter is replaced, gets new storage,
    or is written in place (its version counter moves: ``load_state_dict``, re-initialization and optimizers do;
    fused Adam does not as of torch 2.13, so :func:`hatrl.kernels.optim.adam_step` bumps it). The output is
    ``[B, sum of out dims]``, the networks' outputs side by side; it agrees with their ``forward`` to float32
    rounding (the GEMM kernel differs).

    The networks must have the same depth, activation and activation pattern. ``derive`` computes constants from
    numpy copies of the extra ``tensors`` (e.g. a state-independent log-std) whenever the cache is rebuilt;
    :attr:`derived` holds its result."""

    def __init__(self, mlps: Sequence[MLP | Chain], tensors: Sequence[Tensor] = (),
                 derive: Callable[[list[np.ndarray]], Any] | None = None,
                 columns: Sequence[slice | None] | None = None) -> None:
        chains = [m if isinstance(m, Chain) else Chain(m) for m in mlps]
        self.mlps, self.chains, self.tensors, self.derive = list(mlps), chains, list(tensors), derive
        acts = {c.act for c in chains if any(c.activate)}
        if len({len(c.activate) for c in chains}) != 1 or len({tuple(c.activate) for c in chains}) != 1 \
                or len(acts) > 1:
            raise ValueError("SideBySideNumpy needs networks of one depth, input size and activation")
        self.columns = list(columns) if columns is not None else [None] * len(chains)
        if len(self.columns) != len(chains):
            raise ValueError(f"columns: one per network ({len(chains)}), got {len(self.columns)}")
        widths = {c.arrays()[0][0].shape[0] for c, col in zip(chains, self.columns, strict=True) if col is None}
        if len(widths) > 1:
            raise ValueError("SideBySideNumpy needs networks of one depth, input size and activation")
        self.act = ACTIVATIONS[acts.pop()] if acts else None
        self.activate = chains[0].activate
        self._slots = [(d, name) for c in chains for d, name, _ in c.slots]
        self._cached: list[Tensor] = []
        self._versions: list[int] = []
        self._ptr = 0
        self._plan: list[tuple[bool, np.ndarray, np.ndarray]] = []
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
        layers = [c.arrays() for c in self.chains]
        plan = []
        for layer in range(len(self.activate)):
            blocks = [arrs[layer] for arrs in layers]
            bias = np.concatenate([b for _, b in blocks]).astype(np.float32)
            if layer == 0:
                n_in = max((w.shape[0] if col is None else col.stop) for (w, _), col in zip(blocks, self.columns,
                                                                                            strict=True))
                w_t = np.zeros((n_in, sum(w.shape[1] for w, _ in blocks)), np.float32)
                c = 0
                for (w, _), col in zip(blocks, self.columns, strict=True):
                    w_t[slice(0, w.shape[0]) if col is None else col, c:c + w.shape[1]] = w
                    c += w.shape[1]
                plan.append((False, w_t, bias))
            elif len({w.shape for w, _ in blocks}) == 1 and min(blocks[0][0].shape) >= STACK_MIN_WIDTH:
                stacked = np.ascontiguousarray(np.stack([w for w, _ in blocks]))
                plan.append((True, stacked, bias.reshape(len(blocks), 1, -1)))
            else:
                w_t = np.zeros((sum(w.shape[0] for w, _ in blocks), sum(w.shape[1] for w, _ in blocks)), np.float32)
                r = c = 0
                for w, _ in blocks:
                    w_t[r:r + w.shape[0], c:c + w.shape[1]] = w
                    r, c = r + w.shape[0], c + w.shape[1]
                plan.append((False, w_t, bias))
        self._plan = plan
        self.derived = self.derive([t.detach().numpy().copy() for t in self.tensors]) if self.derive else None
        self._cached = [d[name] for d, name in self._slots] + self.tensors
        self._versions = [q._version for q in self._cached]
        self._ptr = self._cached[0].data_ptr()

    def __call__(self, x: np.ndarray) -> np.ndarray:
        if not self._valid():
            self._rebuild()
        act, activate = self.act, self.activate
        b = x.shape[0]
        stacked_layout = False  # x is [n, B, in] (between stacked layers) rather than [B, n * in]
        for i, (stacked, w, bias) in enumerate(self._plan):
            if stacked:
                if not stacked_layout:
                    x = x.reshape(b, w.shape[0], w.shape[1]).transpose(1, 0, 2)
                x = x @ w
                stacked_layout = True
            else:
                if stacked_layout:
                    x = x.transpose(1, 0, 2).reshape(b, -1)
                x = x @ w
                stacked_layout = False
            x += bias
            if activate[i]:
                x = act(x)
        return x.transpose(1, 0, 2).reshape(b, -1) if stacked_layout else x
