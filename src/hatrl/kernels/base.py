"""The interface of a policy's fast path: :class:`PolicyKernels`."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Collection

import numpy as np
from torch import Tensor, nn

from hatrl.policies.base import Policy, PolicyStep

NumpyObs = np.ndarray | dict[str, np.ndarray]
LossGrads = Callable[[np.ndarray, np.ndarray, np.ndarray],
                     tuple[float, dict[str, float], np.ndarray, np.ndarray, np.ndarray]]
"""``(log_prob, entropy, value) -> (loss, metrics, d_log_prob, d_entropy, d_value)``, all ``[B]`` float32
(:func:`hatrl.kernels.losses.ppo_loss_grads` with the minibatch's data bound)."""


class PolicyKernels(ABC):
    """One policy's computations in numpy, as the engine calls them (observations are normalized float32 numpy
    arrays, or dicts of them). Each method computes what the policy's torch method of the same name computes
    (and :meth:`loss_grads` what autograd computes of the loss), equal to float32 rounding."""

    policy: Policy
    grad_modes: tuple[str, ...] = ()
    """The :data:`~hatrl.kernels.KERNELS` modes under which :meth:`loss_grads` replaces autograd."""
    has_grads: bool = False
    """Whether the engine takes the gradient from :meth:`loss_grads` (set by :func:`~hatrl.kernels.kernels_for`)."""

    @staticmethod
    @abstractmethod
    def applies(policy: Policy) -> bool:
        """Whether these kernels compute ``policy``'s functions (not those of a subclass that changes them)."""

    @abstractmethod
    def act(self, obs: NumpyObs, state: dict[str, Tensor], deterministic: bool = False) -> PolicyStep:
        """:meth:`Policy.act` (torch tensors out), drawing its noise from torch's generator like it."""

    @abstractmethod
    def value(self, obs: NumpyObs, state: dict[str, Tensor]) -> np.ndarray:
        """:meth:`Policy.value` as a float32 array ``[B]``."""

    def loss_grads(self, obs: NumpyObs, actions: np.ndarray, extras: dict[str, np.ndarray], loss: LossGrads,
                   grads: dict[nn.Parameter, np.ndarray], trainable: Collection[str]) -> tuple[float, dict[str, float]]:
        """A minibatch's PPO loss plus the policy's auxiliary loss, and its gradient, without autograd.

        Computes :meth:`Policy.evaluate`'s log-prob, entropy and value of ``actions`` ``[B, A]``, calls ``loss``
        on them, backpropagates its three gradients and that of :meth:`Policy.auxiliary_loss` through the
        networks, and writes d loss / d parameter into ``grads[p]`` (float32 arrays of its shape) for every
        parameter of the groups in ``trainable`` (the others' entries may be left as they are: the engine never
        steps them). Returns ``(loss, metrics)``, the auxiliary loss and its metrics included."""
        raise NotImplementedError(f"{type(self).__name__} has no closed-form gradient; the engine uses autograd")
