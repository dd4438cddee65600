"""Running statistics for observation normalization and reward scaling (numpy, on the rollout path).

The update is the parallel-variance formula of Chan et al. (1979), as in SB3's ``RunningMeanStd``, so a batch
update equals a one-by-one update and the statistics equal numpy's mean/var over everything seen.
"""

from __future__ import annotations

from typing import Any

import numpy as np


class RunningMeanStd:
    """Mean and (population) variance of a stream of arrays of shape ``shape``."""

    def __init__(self, shape: tuple[int, ...] = (), epsilon: float = 1e-4) -> None:
        self.mean = np.zeros(shape, np.float64)
        self.var = np.ones(shape, np.float64)
        # A tiny prior count keeps the first normalization finite; it is SB3's convention.
        self.count = float(epsilon)

    def update(self, x: np.ndarray) -> None:
        """Fold in a batch ``x`` of shape ``[B, *shape]``."""
        x = np.asarray(x, np.float64)
        batch_count = x.shape[0]
        if batch_count == 1:  # the rollout's common case, in fewer operations (each ~1 us at this size)
            # the general formula below with a batch variance of 0 and a count of 1: the terms dropped are a
            # multiplication by 1 and an addition of 0, so the result is the same to the last bit
            delta = x[0] - self.mean
            total = self.count + 1
            self.mean = self.mean + delta / total
            self.var = (self.var * self.count + delta * delta * self.count / total) / total
            self.count = total
            return
        batch_mean, batch_var = x.mean(axis=0), x.var(axis=0)
        delta = batch_mean - self.mean
        total = self.count + batch_count
        self.mean = self.mean + delta * batch_count / total
        m2 = self.var * self.count + batch_var * batch_count + delta**2 * self.count * batch_count / total
        self.var = m2 / total
        self.count = total

    def state_dict(self) -> dict[str, Any]:
        return {"mean": self.mean.copy(), "var": self.var.copy(), "count": self.count}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.mean, self.var, self.count = np.array(d["mean"]), np.array(d["var"]), float(d["count"])


class ObsNormalizer:
    """Per-key running normalization of Box or Dict observations, clipped to ``[-clip, clip]``.

    Observations are numpy arrays ``[B, D]`` (Box) or dicts of them (Dict spaces). Output is float32.
    ``keys`` lists the Dict keys that are normalized (``None``: all); the others pass through as they are (float32,
    not clipped), and their statistics are never updated.
    """

    def __init__(self, shapes: dict[str, tuple[int, ...]] | tuple[int, ...], clip: float = 10.0,
                 enabled: bool = True, eps: float = 1e-8, keys: frozenset[str] | None = None) -> None:
        self.is_dict = isinstance(shapes, dict)
        shapes = shapes if isinstance(shapes, dict) else {"": shapes}
        if keys is not None:
            unknown = sorted(set(keys) - set(shapes))
            if not self.is_dict or unknown:
                raise ValueError(f"observation keys {unknown or sorted(keys)} to normalize are not among this "
                                 f"observation's keys {sorted(k for k in shapes if k) or '(a Box: none)'}")
        self.stats = {k: RunningMeanStd(s) for k, s in shapes.items()}
        self.keys = frozenset(shapes) if keys is None else frozenset(keys)
        self.clip, self.enabled, self.eps = clip, enabled, eps

    def _items(self, obs: Any) -> dict[str, np.ndarray]:
        return obs if self.is_dict else {"": obs}

    def update(self, obs: Any, frozen: frozenset[str] = frozenset()) -> None:
        """Fold ``obs`` into the statistics of every key but the ``frozen`` ones (``""`` for a Box space)."""
        if self.enabled:
            for k, v in self._items(obs).items():
                if k not in frozen and k in self.keys:
                    self.stats[k].update(v)

    def normalize(self, obs: Any) -> Any:
        if not self.enabled:
            out = {k: np.asarray(v, np.float32) for k, v in self._items(obs).items()}
        else:
            out = {}
            for k, v in self._items(obs).items():
                if k not in self.keys:
                    out[k] = np.asarray(v, np.float32)
                    continue
                s = self.stats[k]
                z = (v - s.mean) / np.sqrt(s.var + self.eps)
                # two ufuncs with out=: np.clip's Python wrapper costs more than the arithmetic at this size
                np.minimum(np.maximum(z, -self.clip, out=z), self.clip, out=z)
                out[k] = z.astype(np.float32)
        return out if self.is_dict else out[""]

    def reset_keys(self, keys: list[str]) -> None:
        """Forget the statistics of ``keys`` (e.g. the goal part when transferring to a new task)."""
        for k in keys:
            self.stats[k] = RunningMeanStd(self.stats[k].mean.shape)

    def state_dict(self) -> dict[str, Any]:
        return {k: s.state_dict() for k, s in self.stats.items()}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        for k, s in d.items():
            if k not in self.stats:
                raise KeyError(f"normalizer key {k!r} not in this task's observation keys {list(self.stats)}")
            if tuple(np.shape(s["mean"])) != self.stats[k].mean.shape:
                raise ValueError(f"normalizer key {k!r} has shape {np.shape(s['mean'])}, "
                                 f"this task needs {self.stats[k].mean.shape}")
            self.stats[k].load_state_dict(s)


class RewardScaler:
    """Divides rewards by the running std of a discounted return (SB3 ``VecNormalize`` / CleanRL style).

    The return accumulator restarts for an env when its episode ends (terminated or truncated).
    """

    def __init__(self, n_envs: int, gamma: float, clip: float = 10.0, enabled: bool = True,
                 eps: float = 1e-8) -> None:
        self.stats = RunningMeanStd(())
        self.returns = np.zeros(n_envs, np.float64)
        self.gamma, self.clip, self.enabled, self.eps = gamma, clip, enabled, eps

    def __call__(self, rewards: np.ndarray, episode_end: np.ndarray) -> np.ndarray:
        """Scale ``rewards`` ``[N]`` of one vector step; ``episode_end`` ``[N]`` marks the envs that just ended."""
        if not self.enabled:
            return rewards.astype(np.float32)
        self.returns = self.returns * self.gamma + rewards
        self.stats.update(self.returns)
        out = rewards / np.sqrt(self.stats.var + self.eps)
        np.minimum(np.maximum(out, -self.clip, out=out), self.clip, out=out)  # np.clip's wrapper costs more
        if episode_end.any():
            self.returns[episode_end] = 0.0
        return out.astype(np.float32)

    def state_dict(self) -> dict[str, Any]:
        return {"stats": self.stats.state_dict(), "returns": self.returns.copy()}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.stats.load_state_dict(d["stats"])
        self.returns = np.array(d["returns"], np.float64)
