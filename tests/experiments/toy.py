"""Toy experiments and envs for the runner's tests: jobs of a fraction of a second on the ``hatrl_test`` tasks.

Importable on its own (the SIGKILL test runs a sweep in a subprocess), so it registers what it needs itself.
"""

from __future__ import annotations

import importlib.util
import time
from dataclasses import replace
from pathlib import Path

import gymnasium as gym

from hatrl.experiments.scales import Scale
from hatrl.experiments.specs import Arm, Experiment, Rollout
from hatrl.paper import PAPER_METHODS


def _load_conftest():
    """tests/conftest.py by path, under a name of its own (registers hatrl_test/Counter-v0 and DictCounter-v0
    when a subprocess imports this module outside pytest)."""
    path = Path(__file__).resolve().parents[1] / "conftest.py"
    spec = importlib.util.spec_from_file_location("hatrl_tests_conftest", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


CounterEnv = _load_conftest().CounterEnv


class SlowCounterEnv(CounterEnv):
    """CounterEnv that sleeps ``delay`` s per step, so a sweep can be killed mid-run."""

    def __init__(self, delay: float = 0.002, **kw) -> None:
        super().__init__(**kw)
        self.delay = delay

    def step(self, action):
        time.sleep(self.delay)
        return super().step(action)


class FlakyEnv(CounterEnv):
    """Raises in the constructor while fewer than ``fail_first`` constructions were logged in ``marker``."""

    def __init__(self, marker: str = "", fail_first: int = 1, **kw) -> None:
        n = len(Path(marker).read_text().splitlines()) if Path(marker).exists() else 0
        with open(marker, "a") as fh:
            fh.write("x\n")
        if n < fail_first:
            raise RuntimeError(f"flaky env: construction {n + 1} fails on purpose")
        super().__init__(**kw)


if "hatrl_test/SlowCounter-v0" not in gym.registry:
    gym.register("hatrl_test/SlowCounter-v0", entry_point=SlowCounterEnv, max_episode_steps=5)


def register_flaky(marker: Path, fail_first: int) -> str:
    """(Re-)register ``hatrl_test/Flaky-v0`` with this marker file; returns its id."""
    gym.registry.pop("hatrl_test/Flaky-v0", None)
    gym.register("hatrl_test/Flaky-v0", entry_point=FlakyEnv, max_episode_steps=5,
                 kwargs={"marker": str(marker), "fail_first": fail_first})
    return "hatrl_test/Flaky-v0"


TOY_SCALE = Scale(name="toy", seeds=2, pretrain_steps=64 * 4, transfer_steps=64 * 3, comparison_pairs=(),
                  periods=(), period_pairs=(), quality_stages=(64 * 2, 64 * 4), trajectory_stages=(), n_steps=64,
                  ppo={"n_epochs": 2, "minibatch_size": 32}, checkpoint_every=1)


def toy_experiment(source: str = "hatrl_test/Counter-v0", target: str = "hatrl_test/Counter-v0",
                   staged: bool = False, name: str = "toy") -> Experiment:
    """Scratch and Finetune on ``target``, plus a second Finetune arm that shares the pretraining; ``staged``
    adds transfers from two stages of a staged pretraining."""

    def arms(s: Scale, methods: tuple[str, ...]) -> list[Arm]:
        # without the specs' policy kwargs, so the ids the runner's tests name stay short
        ft, sc = (replace(PAPER_METHODS[k], policy_kwargs={}) for k in ("finetune", "scratch"))
        out = [Arm("A", "Scratch", sc, None, target, s.pretrain_steps, s.transfer_steps),
               Arm("A", "Finetune", ft, source, target, s.pretrain_steps, s.transfer_steps),
               Arm("B", "Finetune", ft, source, target, s.pretrain_steps, s.transfer_steps + 64)]
        if staged:
            out += [Arm("Q", "Finetune", ft, source, target, b, s.transfer_steps, x=float(b),
                        pretrain_chain=s.quality_stages) for b in s.quality_stages]
        return out

    return Experiment(name, "Fig. T", "toy", "a toy experiment", arms, ("finetune", "scratch"),
                      section="comparison")


def slow_experiment() -> Experiment:
    """Scratch runs of 12 slow updates (checkpoint every update) and a finetune chain on SlowCounter."""
    slow = "hatrl_test/SlowCounter-v0"
    return toy_experiment(slow, slow, name="slow")


SLOW_SCALE = replace(TOY_SCALE, pretrain_steps=64 * 12, transfer_steps=64 * 8)
_ = Rollout  # re-exported for tests that build rollout arms
