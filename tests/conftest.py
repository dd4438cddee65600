"""Shared fixtures: tiny deterministic toy envs (registered under ``hatrl_test/``) and fast configs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from hatrl.config import PPOConfig, TrainConfig


class CounterEnv(gym.Env):
    """obs = [t, noise], reward 1 per step; terminates at ``terminate_at`` (if set). TimeLimit truncates."""

    def __init__(self, terminate_at: int | None = None, nan_at: int | None = None) -> None:
        self.observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.terminate_at, self.nan_at = terminate_at, nan_at
        self.t = 0
        self.total = 0

    def _obs(self) -> np.ndarray:
        return np.array([float(self.t), self.np_random.normal()])

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        self.total += 1
        obs = self._obs()
        if self.nan_at is not None and self.total >= self.nan_at:
            obs[0] = np.nan
        return obs, 1.0, self.terminate_at is not None and self.t >= self.terminate_at, False, {}


class DictCounterEnv(CounterEnv):
    """The CounterEnv with a Dict observation {"state", "goal"}, like the paper's tasks."""

    def __init__(self, **kw) -> None:
        super().__init__(**kw)
        self.observation_space = spaces.Dict({"state": spaces.Box(-np.inf, np.inf, (2,), np.float64),
                                              "goal": spaces.Box(-np.inf, np.inf, (3,), np.float64)})

    def _obs(self):
        return {"state": super()._obs(), "goal": self.np_random.normal(size=3)}

    def step(self, action):
        self.t += 1
        self.total += 1
        return self._obs(), 1.0, self.terminate_at is not None and self.t >= self.terminate_at, False, {}


class InfoCounterEnv(CounterEnv):
    """The CounterEnv whose reward is two ``reward_*`` info terms (0.75 + 0.25), with its step count in ``info``."""

    def step(self, action):
        obs, r, term, trunc, _ = super().step(action)
        return obs, r, term, trunc, {"reward_a": 0.75, "reward_b": 0.25, "t": self.t, "label": "not a number"}


for _id, _cls in [("hatrl_test/Counter-v0", CounterEnv), ("hatrl_test/DictCounter-v0", DictCounterEnv),
                  ("hatrl_test/InfoCounter-v0", InfoCounterEnv)]:
    if _id not in gym.registry:
        gym.register(_id, entry_point=_cls, max_episode_steps=5)


def tiny_config(task: str = "InvertedPendulum-v5", **kw) -> TrainConfig:
    """A configuration that runs an update in a fraction of a second."""
    ppo = dict(n_steps=64, n_epochs=2, minibatch_size=32)
    ppo.update(kw.pop("ppo", {}))
    base = dict(task=task, total_steps=64 * 4, seed=0, tensorboard=False, checkpoint_every=1)
    base.update(kw)
    return TrainConfig(**base, ppo=PPOConfig(**ppo))


@pytest.fixture
def one_torch_thread():
    """Tiny tensors: torch's thread pool only adds overhead, ~30x on a busy 2-core machine (as train() does).
    A module uses it with ``pytestmark = pytest.mark.usefixtures("one_torch_thread")``."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture
def tiny():
    return tiny_config


def script_module(relpath: str):
    """Generator for a fixture: the repository's script ``relpath`` (e.g. ``benchmarks/method_cost.py``) imported
    as a module under a name of its own (in ``sys.modules`` while the test runs: its dataclasses look their module
    up), removed afterwards. ``yield from script_module(...)`` in a fixture."""
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / relpath
    spec = importlib.util.spec_from_file_location(f"{path.stem}_under_test", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    try:
        spec.loader.exec_module(mod)
        yield mod
    finally:
        sys.modules.pop(spec.name, None)


@pytest.fixture
def restamp_tool():
    """``tools/restamp_removed_options.py`` as a module (its ``main(argv)`` is the command)."""
    yield from script_module("tools/restamp_removed_options.py")


def train_interrupted(cfg: TrainConfig, out, monkeypatch, after: int) -> None:
    """Train ``cfg`` into ``out`` and stop it as a kill between checkpoints would, after ``after`` updates (a
    KeyboardInterrupt out of the next one); the engine is restored afterwards, so ``--resume`` runs normally."""
    from hatrl.algos.ppo import PPO
    from hatrl.train import train

    calls = {"n": 0}
    orig = PPO.iterate

    def crash(self):
        if calls["n"] == after:
            raise KeyboardInterrupt
        calls["n"] += 1
        return orig(self)

    monkeypatch.setattr(PPO, "iterate", crash)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, out, progress=False)
    monkeypatch.setattr(PPO, "iterate", orig)
