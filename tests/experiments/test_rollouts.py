"""Rollouts of saved policies: ant torso xy toward a fixed goal, and under random gating weights."""

from __future__ import annotations

import numpy as np
import pytest

from hatrl.config import PPOConfig, TrainConfig
from hatrl.errors import ConfigError
from hatrl.experiments.rollouts import goal_trajectories, random_weight_trajectories
from hatrl.train import train

TINY = PPOConfig(n_steps=64, n_epochs=1, minibatch_size=64)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("runs")
    small = {"primitive_trunk": [32], "primitive_branch": [16], "gating_state_hidden": [16],
             "gating_goal_hidden": [16], "gating_hidden": [16]}
    hat = train(TrainConfig(task="hatrl/AntArc3-v0", method="hat", total_steps=64, tensorboard=False,
                            policy_kwargs=small, ppo=TINY), d / "hat", progress=False)
    flat = train(TrainConfig(task="hatrl/AntArc3-v0", method="gaussian", total_steps=64, tensorboard=False,
                             ppo=TINY), d / "flat", progress=False)
    return hat, flat


def test_goal_trajectories_head_for_the_fixed_goal(runs):
    theta = 2 * np.pi / 3
    for run in runs:
        res = goal_trajectories(run, theta=theta, episodes=2, seed=0, max_steps=15)
        assert res["env_steps_trained"] == 64 and len(res["episodes"]) == 2
        for ep in res["episodes"]:
            xy = np.asarray(ep["xy"])
            assert xy.shape[1] == 2 and 2 <= len(xy) <= 16 and ep["steps"] == len(xy) - 1
            d = np.asarray(ep["goal"]) - xy[0]
            assert np.linalg.norm(d) == pytest.approx(5.0, abs=1e-6)  # goal_radius from the start position
            assert np.arctan2(d[1], d[0]) == pytest.approx(theta, abs=1e-6)  # exactly in direction theta
            assert ep["min_distance"] <= np.linalg.norm(d) + 0.5
        assert res["episodes"][0]["xy"] != res["episodes"][1]["xy"]  # seeded per episode: different starts
        assert goal_trajectories(run, theta=theta, episodes=1, seed=0, max_steps=5)["episodes"][0]["xy"] == \
            res["episodes"][0]["xy"][:6]  # reproducible


def test_random_weight_trajectories_use_the_primitives(runs):
    hat, flat = runs
    res = random_weight_trajectories(hat, samples=3, steps=10, seed=1)
    assert len(res["samples"]) == 3 and res["spread"] >= 0
    ws = np.array([s["w"] for s in res["samples"]])
    assert ws.shape == (3, 8) and ((0 <= ws) & (ws <= 1)).all() and not np.allclose(ws[0], ws[1])
    assert all(len(s["xy"]) <= 11 for s in res["samples"])
    with pytest.raises(ConfigError, match="MCP/HAT"):
        random_weight_trajectories(flat, samples=1, steps=2)


def test_evaluate_rollout_job_records_the_task_measures_without_touching_the_run(runs, tmp_path):
    import json
    import shutil

    from hatrl.experiments.jobs import Job
    from hatrl.experiments.work import execute

    out = tmp_path / "res"
    shutil.copytree(runs[1], out / "runs" / "flat")
    before = sorted(p.name for p in (out / "runs" / "flat").iterdir())
    job = Job("rollouts/evaluate/episodes2/flat", "rollout", 0, deps=("runs/flat",), steps=2000,
              rollout={"kind": "evaluate", "run": "runs/flat", "params": {"episodes": 2}})
    execute(job, out)
    res = json.loads((out / job.id / "rollout.json").read_text())
    assert res["episodes"] == 2 and res["deterministic"] and len(res["returns"]) == 2
    terms = res["reward_terms_mean"]
    assert {"reward_progress", "reward_survive", "reward_ctrl"} <= set(terms)
    # the terms are the reward: they add up to the return
    assert sum(terms.values()) == pytest.approx(res["return_mean"], rel=1e-6, abs=1e-6)
    assert "goals_reached" in res["info_at_end_mean"]
    assert sorted(p.name for p in (out / "runs" / "flat").iterdir()) == before  # no eval.json written there
