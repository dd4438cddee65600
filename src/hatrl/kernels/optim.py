"""The engine's optimizer kernels: gradient clipping, one gradient buffer for numpy backwards, Adam's step.

These are the engine's speed paths around ``torch.nn.utils.clip_grad_norm_`` and ``Optimizer.step``. Several
call private torch APIs (``torch._foreach_norm``, ``torch._foreach_mul_``, ``torch._foreach_add_``,
``torch._fused_adam_``, the optimizer's hook dictionaries, ``torch.autograd.graph.increment_version``), known to
work on the locked torch (``requirements/lock.txt``). Each is looked up once here, and where a newer torch lacks
it the public equivalent is used instead (:data:`PRIVATE` says which are present): a torch that drops one slows
hatrl down instead of breaking it. The tests run both paths (``tests/test_kernels.py``).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

try:  # the version-counter bump of in-place kernels that do not bump it themselves
    from torch.autograd.graph import increment_version as _increment_version
except ImportError:  # pragma: no cover - depends on the torch version
    _increment_version = None

PRIVATE: dict[str, object | None] = {
    "foreach_norm": getattr(torch, "_foreach_norm", None),
    "foreach_mul_": getattr(torch, "_foreach_mul_", None),
    "foreach_add_": getattr(torch, "_foreach_add_", None),
    "fused_adam_": getattr(torch, "_fused_adam_", None),
    "increment_version": _increment_version,
}
"""The private torch functions the fast paths call, ``None`` where this torch lacks one (then the public
fallback runs). Tests set entries to ``None`` to run the fallbacks on a torch that has them all."""


@torch.no_grad()
def clip_grad_norm(params: list[torch.nn.Parameter], max_norm: float) -> float:
    """Global-norm gradient clipping, as ``torch.nn.utils.clip_grad_norm_`` (gradients scaled by
    ``max_norm / (norm + 1e-6)`` when that is below 1; the coefficient is computed in float64, so it can differ
    from torch's float32 one in the last bit), with foreach kernels and none of its per-call checks; the norm is
    read once (a CPU scalar) so an unclipped step skips the scaling. Returns the norm before clipping."""
    grads = [q.grad for q in params if q.grad is not None]
    if not grads:
        return 0.0
    foreach_norm = PRIVATE["foreach_norm"]
    norms = foreach_norm(grads) if foreach_norm else [torch.linalg.vector_norm(g) for g in grads]
    value = float(torch.linalg.vector_norm(torch.stack(norms)))
    coef = max_norm / (value + 1e-6)
    if coef < 1.0:
        c = torch.tensor(coef, dtype=grads[0].dtype)
        foreach_mul = PRIVATE["foreach_mul_"]
        if foreach_mul:
            foreach_mul(grads, c)
        else:
            for g in grads:
                g.mul_(c)
    return value


def clip_grad_norm_numpy(segments: list[np.ndarray], max_norm: float) -> float:
    """:func:`clip_grad_norm` over gradients that live in the float32 ``segments`` of one buffer
    (:func:`gradient_buffer`): one numpy op per parameter group instead of torch's foreach kernels over every
    parameter (a fifth of the flat policy's numpy update; ``benchmarks/results/hat_cost.md``)."""
    value = math.sqrt(sum(float(np.dot(s, s)) for s in segments))
    coef = max_norm / (value + 1e-6)
    if coef < 1.0:
        for s in segments:
            s *= np.float32(coef)
    return value


def gradient_buffer(groups: dict[str, list[torch.nn.Parameter]], trainable: list[str]
                    ) -> tuple[dict[torch.nn.Parameter, np.ndarray], list[np.ndarray]]:
    """One zeroed float32 buffer for every parameter's gradient, group after group, for a policy's numpy
    backward: ``({parameter: numpy view of its gradient}, [the training groups' stretches of the buffer])``.
    The training groups' parameters get their views as ``.grad`` (what Adam steps); the frozen groups' gradients
    are computed but never attached, so the frozen parameters stay untouched. Contiguous stretches make the
    global norm and the clipping one numpy op per group (:func:`clip_grad_norm_numpy`)."""
    flat = torch.zeros(sum(q.numel() for ps in groups.values() for q in ps))
    flat_np = flat.numpy()
    views: dict[torch.nn.Parameter, np.ndarray] = {}
    segments = []
    off = 0
    for g, ps in groups.items():
        start = off
        for q in ps:
            view = flat[off:off + q.numel()].view(q.shape)
            views[q] = view.numpy()
            if g in trainable:
                q.grad = view
            off += q.numel()
        if g in trainable:
            segments.append(flat_np[start:off])
    return views, segments


def _hooks(opt: torch.optim.Optimizer) -> tuple | None:
    """Every step hook that ``opt.step()`` would call, or None where this torch keeps them elsewhere."""
    from torch.optim import optimizer as _opt_mod

    try:
        return (opt._optimizer_step_pre_hooks, opt._optimizer_step_post_hooks,
                _opt_mod._global_optimizer_pre_hooks, _opt_mod._global_optimizer_post_hooks)
    except AttributeError:
        return None


def fast_adam_ok(opt: torch.optim.Optimizer) -> bool:
    """Whether :func:`adam_step` may skip ``opt.step()``: fused CPU Adam groups with plain options (one group, or
    one per learning rate: ``--group-lr``), no hooks, and the private kernels present."""
    if type(opt) is not torch.optim.Adam or PRIVATE["fused_adam_"] is None or PRIVATE["foreach_add_"] is None:
        return False
    hooks = _hooks(opt)
    return hooks is not None and not any(hooks) and all(
        bool(g.get("fused")) and not g.get("amsgrad") and not g.get("maximize") and not g.get("capturable")
        and not g.get("differentiable") and not g.get("decoupled_weight_decay", False)
        and not isinstance(g["lr"], Tensor)
        and all(q.device.type == "cpu" and q.dtype == torch.float32 for q in g["params"])
        for g in opt.param_groups)


def bump_versions(params: list[torch.nn.Parameter]) -> None:
    """Move the version counters of ``params``, written in place by a kernel that does not move them (the fused
    Adam, as of torch 2.13): caches of the weights key on them
    (:class:`~hatrl.kernels.nets.SideBySideNumpy`). Without the private bump, an in-place multiply by one
    (bit-preserving, -0.0 and NaN included) moves them."""
    bump = PRIVATE["increment_version"]
    if bump is not None:
        bump(params)
        return
    with torch.no_grad():
        for q in params:
            q.mul_(1.0)


def adam_step(opt: torch.optim.Adam, params: list[torch.nn.Parameter], fast: bool) -> None:
    """``opt.step()`` over ``params`` (those with a gradient; Adam skips the others), calling the fused kernel
    directly when ``fast`` (see :func:`fast_adam_ok`); then the stepped parameters' version counters move.

    ``Optimizer.step`` wraps that one kernel in ~0.1 ms of Python per call (profiler records, hooks, state
    initialization, grouping tensors by device): a tenth of a 64-sample minibatch step of the 64x64 MLPs here.
    This is the same kernel with the same arguments and the optimizer's own state tensors, so the result is
    bit-identical and ``opt.state_dict()`` is unchanged; a parameter without Adam state yet (its first step) goes
    through ``opt.step()``, which initializes it (and steps every parameter of ``opt`` that has a gradient: the
    caller keeps the others' ``.grad`` None, as :meth:`~hatrl.algos.ppo.PPO.update` does for the frozen
    groups)."""
    stepped = [q for q in params if q.grad is not None]
    if not stepped:
        return
    if fast and all(opt.state.get(q) for q in stepped):
        state = opt.state
        chosen = set(stepped)
        for g in opt.param_groups:  # one kernel call per learning rate (one group: the whole step)
            mine = [q for q in g["params"] if q in chosen] if len(opt.param_groups) > 1 else stepped
            if not mine:
                continue
            sts = [state[q] for q in mine]
            beta1, beta2 = g["betas"]
            steps = [st["step"] for st in sts]
            PRIVATE["foreach_add_"](steps, 1)
            PRIVATE["fused_adam_"](mine, [q.grad for q in mine], [st["exp_avg"] for st in sts],
                                   [st["exp_avg_sq"] for st in sts], [], steps, amsgrad=False, lr=g["lr"],
                                   beta1=beta1, beta2=beta2, weight_decay=g["weight_decay"], eps=g["eps"],
                                   maximize=False, grad_scale=None, found_inf=None)
    else:
        opt.step()
    bump_versions(stepped)
