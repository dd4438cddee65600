"""The one policy interface every method implements (flat Gaussian, MCP/HAT, option-critic, MLSH master).

The engine only ever calls the methods below, so a new method never changes the engine's shape:
hierarchy-specific outputs (gating weights, option ids, terminations) travel in ``extras`` dicts, which the
rollout buffer stores per step and hands back to :meth:`Policy.evaluate` at update time (Brax's convention).

Shapes: ``B`` is a batch of states (envs at rollout time, a minibatch at update time), ``A`` the action size.
``Obs`` is a float32 tensor ``[B, D]`` for Box spaces, or a dict of such tensors for Dict spaces.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor, nn

Obs = Tensor | dict[str, Tensor]


@dataclass
class PolicyStep:
    """What :meth:`Policy.act` returns for one vector step."""

    actions: Tensor  # [B, A] raw (unclipped) actions; the engine clips to the action bounds for the env
    log_prob: Tensor  # [B]
    value: Tensor  # [B]
    extras: dict[str, Tensor] = field(default_factory=dict)  # [B, ...] each; stored in the rollout buffer
    state: dict[str, Tensor] = field(default_factory=dict)  # the recurrent state for the next step


@dataclass
class PolicyEval:
    """What :meth:`Policy.evaluate` returns for a minibatch."""

    log_prob: Tensor  # [B]
    entropy: Tensor  # [B] (an estimate where no closed form exists)
    value: Tensor  # [B]
    extras: dict[str, Tensor] = field(default_factory=dict)  # e.g. weights, for auxiliary losses


class Policy(nn.Module, ABC):
    """Base class. Subclasses build their networks in ``__init__`` and implement the abstract methods."""

    @abstractmethod
    def act(self, obs: Obs, state: dict[str, Tensor], deterministic: bool = False) -> PolicyStep:
        """Sample (or, if ``deterministic``, take the mode of) an action for each state in ``obs``."""

    @abstractmethod
    def evaluate(self, obs: Obs, actions: Tensor, extras: dict[str, Tensor]) -> PolicyEval:
        """Log-prob, entropy and value of the stored ``actions`` ``[B, A]`` under the current parameters."""

    @abstractmethod
    def value(self, obs: Obs, state: dict[str, Tensor]) -> Tensor:
        """State value ``[B]`` (used to bootstrap at the end of the rollout and at truncations)."""

    @abstractmethod
    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        """Named, disjoint groups covering every parameter, e.g. ``{"actor": [...], "critic": [...]}``.

        A training schedule chooses which groups an update trains; the others stay bit-identical.
        """

    def group_inputs(self) -> dict[str, tuple[str, ...] | None]:
        """Which observation keys (of a Dict space) each parameter group reads; ``None``: every key (and the
        whole observation of a Box space). Default: every group reads everything.

        A frozen group must stay frozen *in function*: the same action distribution for the same raw state. So
        the engine freezes a key's normalization statistics during every update in which a group that reads it
        is frozen (e.g. the ``state`` statistics while MCP's primitives are frozen); the other keys' statistics
        go on adapting to the new task."""
        return {g: None for g in self.parameter_groups()}

    # ---- optional hooks, with the defaults a flat policy needs ----

    def initial_state(self, n: int) -> dict[str, Tensor]:
        """Recurrent/hierarchical state for ``n`` fresh episodes (flat policies: none)."""
        return {}

    def reset_state(self, state: dict[str, Tensor], episode_start: Tensor) -> dict[str, Tensor]:
        """Reset ``state`` where ``episode_start`` ``[B]`` (bool) is set; called after every vector step."""
        if not state:
            return state
        fresh = self.initial_state(episode_start.shape[0])
        return {k: torch.where(episode_start.view(-1, *([1] * (v.dim() - 1))), fresh[k], v)
                for k, v in state.items()}

    def auxiliary_loss(self, obs: Obs, ev: PolicyEval) -> tuple[Tensor, dict[str, Tensor]]:
        """An extra loss added to PPO's (e.g. HAT's -alpha*DR - beta*UR) and its metrics."""
        return torch.zeros(()), {}

    def postprocess_rollout(self, roll: dict[str, Any], gamma: float, gae_lambda: float) -> None:
        """Edit a finished rollout in place before it is flattened into minibatches.

        ``roll`` holds numpy ``[T, N, ...]`` arrays ``obs`` (dict or array), ``actions``, ``log_probs``, ``values``,
        ``next_values``, ``rewards`` (scaled), ``terminated``, ``episode_end``, ``advantages``, ``returns``, and torch
        ``[T, N, ...]`` dicts ``extras`` and ``states``. A hierarchical policy may add entries to ``extras`` (e.g.
        macro-step advantages for an MLSH master, termination advantages for option-critic) — they reach
        :meth:`evaluate` per minibatch — or replace ``advantages``/``returns``. Default: nothing.
        """

    def reset_group(self, name: str) -> None:
        """Re-initialize the parameters of group ``name`` (for schedules that reset a group mid-run)."""
        raise NotImplementedError(f"{type(self).__name__} cannot reset group {name!r}")

    def rollout_diagnostics(self, extras: dict[str, Tensor]) -> dict[str, float]:
        """Method diagnostics from a rollout's extras ``[T, N, ...]`` (e.g. per-primitive utilization)."""
        return {}

    def check_compatible(self, other: Policy) -> None:
        """Raise a ValueError that says why ``other``'s parameters cannot initialize this policy."""
        mine, theirs = self.state_dict(), other.state_dict()
        for k, v in mine.items():
            if k in theirs and theirs[k].shape != v.shape:
                raise ValueError(f"parameter {k} has shape {tuple(theirs[k].shape)} in the source run, "
                                 f"{tuple(v.shape)} here")
