"""The engine's rollout data: the buffers a rollout fills step by step, the flattened :class:`RolloutBatch` the update
reads, and its shuffled minibatches (:func:`minibatches`). Observations are arrays, or dicts of arrays for a Dict
space, throughout.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor


def to_torch(obs: Any) -> Any:
    """Tensors sharing the memory of a numpy observation (or of a dict's arrays)."""
    if isinstance(obs, dict):
        return {k: torch.from_numpy(v) for k, v in obs.items()}
    return torch.from_numpy(obs)


def all_finite(obs: Any) -> bool:
    """Whether every number of an observation (or of a dict's arrays) is finite."""
    if isinstance(obs, dict):
        return all(np.isfinite(v).all() for v in obs.values())
    return bool(np.isfinite(obs).all())


def _index_obs(obs: Any, idx: Any) -> Any:
    if isinstance(obs, dict):
        return {k: v[idx] for k, v in obs.items()}
    return obs[idx]


def _numpy_views(x: Any) -> Any:
    """Numpy views of a tensor or of a dict's tensors (no copy)."""
    return {k: v.numpy() for k, v in x.items()} if isinstance(x, dict) else x.numpy()


def rollout_buffer(bufs: dict[str, Tensor], key: str, steps: int, like: Tensor) -> Tensor:
    """The rollout buffer ``[steps, *like.shape]`` of ``key``, allocated at its first step (a ``setdefault``
    would build a new ``[T, ...]`` tensor at every step only to throw it away)."""
    buf = bufs.get(key)
    if buf is None:
        buf = bufs[key] = torch.zeros((steps, *like.shape), dtype=like.dtype)
    return buf


def stack_obs(items: list[Any]) -> Any:
    """Single observations (arrays, or dicts of arrays) stacked along a new first axis."""
    if isinstance(items[0], dict):
        return {k: np.stack([o[k] for o in items]) for k in items[0]}
    return np.stack(items)


@dataclass
class RolloutBatch:
    """One rollout, flattened for the update: every tensor ``[T * N, ...]``, step-major (``t * N + env``)."""

    obs: Any
    """Normalized observations: a tensor, or a dict of tensors for a Dict space."""
    actions: Tensor
    log_probs: Tensor
    """Log-probabilities of the actions under the rollout's policy."""
    values: Tensor
    """V(s) under the rollout's critic."""
    advantages: Tensor
    returns: Tensor
    """advantages + values: the critic's targets."""
    extras: dict[str, Tensor]
    """The policy's per-step extras (:attr:`PolicyStep.extras`, and what :meth:`Policy.postprocess_rollout` added)."""
    states: dict[str, Tensor]
    """The policy's recurrent state in which each action was taken."""
    extras_tn: dict[str, Tensor]
    """:attr:`extras` unflattened, ``[T, N, ...]`` (for :meth:`Policy.rollout_diagnostics`)."""

    @property
    def size(self) -> int:
        return self.actions.shape[0]


def minibatches(batch: RolloutBatch, minibatch_size: int, as_numpy: bool) -> Iterator[tuple[Any, dict, dict]]:
    """One epoch's minibatches ``(obs, {actions, log_probs, advantages, values, returns}, extras)`` of
    ``minibatch_size`` samples (the last may be smaller): the batch shuffled by one ``torch.randperm``, drawn when
    the first is taken (the same draw on both gradient paths), then sliced (views, no gather per minibatch).
    ``as_numpy``: numpy views of the same arrays. Recurrent states ride in the extras as ``state/NAME``."""
    obs_all: Any = batch.obs
    data: dict[str, Any] = {"actions": batch.actions, "log_probs": batch.log_probs,
                            "advantages": batch.advantages, "values": batch.values, "returns": batch.returns}
    extras: dict[str, Any] = {**batch.extras, **{f"state/{k}": v for k, v in batch.states.items()}}
    perm: Any = torch.randperm(batch.size)
    if as_numpy:
        obs_all, data, extras, perm = (_numpy_views(obs_all), _numpy_views(data), _numpy_views(extras),
                                       perm.numpy())
    sh_obs = _index_obs(obs_all, perm)
    sh = {k: v[perm] for k, v in data.items()}
    sh_extras = {k: v[perm] for k, v in extras.items()}
    for start in range(0, batch.size, minibatch_size):
        sl = slice(start, start + minibatch_size)
        yield _index_obs(sh_obs, sl), {k: v[sl] for k, v in sh.items()}, {k: v[sl] for k, v in sh_extras.items()}
