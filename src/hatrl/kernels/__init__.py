"""The fast paths, in one place: numpy kernels for the policies and the engine's optimizer kernels.

Every policy states its method once, in torch (``hatrl.policies``); what makes it fast lives here, behind one
interface the engine chooses explicitly (:func:`kernels_for`, by :attr:`hatrl.config.PPOConfig.kernels`):

* ``"torch"``: the plain path. Inference through :meth:`Policy.act`/:meth:`Policy.value` under ``no_grad``, every
  gradient from autograd. The reference every fast path is tested against (``tests/test_fast_paths.py``).
* ``"numpy-flat"``: rollout inference through the policy's numpy kernels (:class:`PolicyKernels`: the flat
  policy, :mod:`hatrl.kernels.flat`; the composite, :mod:`hatrl.kernels.composite`; option-critic and MLSH,
  :mod:`hatrl.kernels.option_critic`, :mod:`hatrl.kernels.mlsh`), and the closed-form numpy gradient of the flat
  policy's loss; the other policies' gradients from autograd. For work on a hierarchical policy's training loss:
  its closed form is derived by hand for the loss its torch policy computes today, so a term changed or added in
  torch is followed by autograd here (at the numpy rollout's speed) and by the closed form only once it is
  derived too; and for comparing a policy's updates with autograd's over a whole run.
* ``"numpy"`` (the default): the same and the closed-form gradients of the composite (the product-of-Gaussians
  log-density, entropy, DR and UR), option-critic and MLSH too, equal to autograd to float32 rounding: the
  fastest (``benchmarks/results/hat_cost.md``, ``benchmarks/results/method_cost.md``).

A run records its path in its config (:attr:`hatrl.config.PPOConfig.kernels`) and resumes bit-exactly on it: the
paths agree to float32 rounding, not bit for bit. (Option-Critic and MLSH ran the torch path under every mode
until their kernels were added: a run of theirs made before resumes on the kernels, to float32 rounding.)

Why numpy: at the rollout's batch of a few states and PPO's minibatch of 32-64, a torch op's dispatch (~4 us)
and an autograd node's (~10 us) cost more than these small layers' arithmetic; a numpy op costs ~1 us. A fast path
changes the floating-point rounding (a different GEMM kernel), never the distribution: the same random draws,
the same shuffles, the same frozen groups.

:mod:`hatrl.kernels.optim`: gradient clipping, one gradient buffer for the numpy backward passes, Adam's step,
each private torch API behind a tested public fallback.
"""

from __future__ import annotations

import weakref

import torch

from hatrl.config import KERNELS
from hatrl.kernels.base import LossGrads, NumpyObs, PolicyKernels
from hatrl.policies.base import Obs, Policy, PolicyStep


def _registry() -> list[type[PolicyKernels]]:
    from hatrl.kernels.composite import CompositeKernels
    from hatrl.kernels.flat import FlatKernels
    from hatrl.kernels.mlsh import MLSHKernels
    from hatrl.kernels.option_critic import OptionCriticKernels

    return [FlatKernels, CompositeKernels, OptionCriticKernels, MLSHKernels]


def kernels_for(policy: Policy, mode: str) -> PolicyKernels | None:
    """``policy``'s numpy kernels under ``mode`` (one of :data:`KERNELS`), or None: the plain torch path."""
    if mode not in KERNELS:
        raise ValueError(f"kernels must be one of {', '.join(KERNELS)}, got {mode!r}")
    if mode == "torch":
        return None
    for cls in _registry():
        if cls.applies(policy):
            kern = cls(policy)
            kern.has_grads = mode in cls.grad_modes
            return kern
    return None


_INFERENCE: weakref.WeakKeyDictionary[Policy, PolicyKernels | None] = weakref.WeakKeyDictionary()


@torch.no_grad()
def act(policy: Policy, obs: Obs, state: dict[str, torch.Tensor], deterministic: bool = False) -> PolicyStep:
    """One inference step outside the engine (evaluation, videos): the policy's numpy kernels where it has them
    (as the engine's rollout), else :meth:`Policy.act` under ``no_grad``."""
    if policy not in _INFERENCE:
        _INFERENCE[policy] = kernels_for(policy, "numpy-flat")
    kern = _INFERENCE[policy]
    if kern is None:
        return policy.act(obs, state, deterministic)
    np_obs = {k: v.numpy() for k, v in obs.items()} if isinstance(obs, dict) else obs.numpy()
    return kern.act(np_obs, state, deterministic)


__all__ = ["KERNELS", "LossGrads", "NumpyObs", "PolicyKernels", "act", "kernels_for"]
