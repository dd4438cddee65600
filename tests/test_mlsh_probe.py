"""benchmarks/mlsh_probe.py: the master's choice against the goal's angle, from a run's checkpoint."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hatrl.train import train
from tests.conftest import script_module, tiny_config

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def probe_mod():
    yield from script_module("benchmarks/mlsh_probe.py")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("probe")
    return {m: train(tiny_config("hatrl/AntContinuousGoal-v0", method=m, total_steps=64), root / m, progress=False)
            for m in ("mlsh", "gaussian")}


class _GoalMaster(torch.nn.Module):
    """A master that steers by the goal alone: logits (g_x, g_y, -g_x, -g_y) x 10 of the normalized goal."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        g = x[:, :2]  # the policy's obs_keys put "goal" first (checked below)
        return 10.0 * torch.cat([g, -g], -1)


def test_the_probe_gives_the_masters_softmax_at_each_angle_and_a_steering_master_spreads(probe_mod, runs,
                                                                                         monkeypatch, capsys):
    thetas, probs = probe_mod.probe(str(runs["mlsh"]), steps=12, every=3, angles=4)
    np.testing.assert_allclose(thetas, [-np.pi, -np.pi / 2, 0.0, np.pi / 2])
    assert probs.shape == (4, 4)
    np.testing.assert_allclose(probs.sum(1), 1.0, rtol=1e-5)
    assert (probs.max(0) - probs.min(0)).max() < 0.1  # a fresh master (gain 0.01) is near uniform everywhere

    import hatrl.agent

    real = hatrl.agent.load_agent

    def steering(run, *a, **kw):
        agent = real(run, *a, **kw)
        assert agent.policy.obs_keys[0] == "goal"
        agent.policy.master = _GoalMaster()
        return agent

    monkeypatch.setattr(hatrl.agent, "load_agent", steering)
    _, probs = probe_mod.probe(str(runs["mlsh"]), steps=12, every=3, angles=4)
    assert (probs.max(0) - probs.min(0)).max() > 0.5  # its choices move with the goal's angle
    assert probe_mod.main([str(runs["mlsh"]), "--steps", "12", "--angles", "4"]) == 0
    out = capsys.readouterr().out
    assert "| goal angle | sub 0 | sub 1 | sub 2 | sub 3 |" in out and "| spread (max - min) |" in out


def test_a_run_that_is_not_mlsh_is_refused_with_one_line(probe_mod, runs, capsys):
    assert probe_mod.main([str(runs["gaussian"])]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not an MLSH run" in err[0]
