"""Frozen means frozen in function: a frozen group's outputs, as a function of the *raw* observation, do not move
during transfer, because the normalization statistics of the keys it reads are frozen with it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from hatrl.train import build, train
from hatrl.transfer import init_transfer
from tests.conftest import tiny_config

SMALL = {"primitive_trunk": [16], "primitive_branch": [8], "gating_state_hidden": [8], "gating_goal_hidden": [8],
         "gating_hidden": [8], "critic_hidden": [8], "n_primitives": 4}
TASK = "hatrl/AntContinuousGoal-v0"  # Dict(state, goal) observations that move a lot under random actions


def _raw_observations(n: int = 64) -> dict[str, np.ndarray]:
    import gymnasium as gym

    env = gym.make(TASK, max_episode_steps=50)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    rows = []
    for _ in range(n):
        rows.append(obs)
        obs, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 8).astype(np.float32))
        if term or trunc:
            obs, _ = env.reset()
    env.close()
    return {k: np.stack([r[k] for r in rows]) for k in rows[0]}


def _outputs(engine, raw):
    """Each group's function of the raw observations: the primitives' / sub-policies' (mean, log-std) and the
    gating's logits."""
    obs = {k: torch.from_numpy(v) for k, v in engine.obs_norm.normalize(raw).items()}
    p = engine.policy
    with torch.no_grad():
        if hasattr(p, "primitive_params"):
            s, g = p._split(obs)
            return {"primitives": torch.cat(p.primitive_params(s), -1), "gating": p.gating_logits(s, g)}
        return {"subpolicies": p.sub_means(obs["state"])}


@pytest.mark.parametrize("method,pre,mk,frozen_by_phase,goal_adapts", [
    ("mcp", "mcp", {}, {"gating+critic": ["primitives"]}, True),
    # the goal's statistics adapt in the gating phases (the gating, frozen in the primitives phase, reads it)
    ("hat", "hat", {"period": 2}, {"gating": ["primitives"], "primitives": ["gating"]}, True),
    ("mlsh", "mlsh", {}, {"master": ["subpolicies"]}, False),  # its frozen critic reads the goal
])
def test_a_frozen_groups_function_of_the_raw_state_is_unchanged_by_transfer_updates(tmp_path, method, pre, mk,
                                                                                    frozen_by_phase, goal_adapts):
    pkw = SMALL if pre != "mlsh" else {"hidden": [8]}
    pre_mk = {"warmup_updates": 1, "joint_updates": 1} if pre == "mlsh" else {}
    src = train(tiny_config(TASK, method=pre, policy_kwargs=pkw, method_kwargs=pre_mk), tmp_path / "src",
                progress=False)
    cfg = tiny_config(TASK, method=method, policy_kwargs=pkw, init_from=str(src), seed=5, method_kwargs=mk,
                      total_steps=64 * 6)
    engine, envs = build(cfg)
    init_transfer(cfg, engine)
    engine.reset(cfg.seed)
    raw = _raw_observations()
    goal_counts = []
    phases = set()
    try:
        for _ in range(6):
            before = _outputs(engine, raw)
            state_before = engine.obs_norm.stats["state"].state_dict()
            row = engine.iterate()
            phases.add(row["train/phase"])
            after = _outputs(engine, raw)
            for group in frozen_by_phase[row["train/phase"]]:
                assert torch.equal(before[group], after[group]), f"{group} moved in function ({row['train/phase']})"
            assert engine.obs_norm.stats["state"].count == state_before["count"]  # every phase freezes a reader
            goal_counts.append(engine.obs_norm.stats["goal"].count)
    finally:
        envs.close()
    assert phases == set(frozen_by_phase)
    # the goal's statistics go on adapting where no frozen group reads the goal
    assert (goal_counts[-1] > goal_counts[0]) == goal_adapts


def test_flat_and_pretraining_runs_keep_updating_every_statistic(tmp_path):
    for method in ("gaussian", "hat"):
        cfg = tiny_config(TASK, method=method, policy_kwargs=SMALL if method == "hat" else {}, total_steps=64 * 2)
        engine, envs = build(cfg)
        engine.reset(cfg.seed)
        counts = {k: s.count for k, s in engine.obs_norm.stats.items()}
        engine.iterate()
        envs.close()
        assert all(engine.obs_norm.stats[k].count == counts[k] + 64 for k in counts), method


def test_freeze_obs_norm_off_lets_every_statistic_adapt_and_the_frozen_primitives_drift(tmp_path):
    """The switch that measures what the freezing does (issue 15, item 4): off, MCP's frozen primitives keep
    their parameters but not their function of the raw state."""
    src = train(tiny_config(TASK, method="mcp", policy_kwargs=SMALL), tmp_path / "src", progress=False)
    cfg = tiny_config(TASK, method="mcp", policy_kwargs=SMALL, init_from=str(src), seed=5, total_steps=64 * 2)
    cfg = dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, freeze_obs_norm=False))
    engine, envs = build(cfg)
    init_transfer(cfg, engine)
    engine.reset(cfg.seed)
    raw = _raw_observations()
    try:
        params = [p.detach().clone() for p in engine.policy.parameter_groups()["primitives"]]
        count = engine.obs_norm.stats["state"].count
        before = _outputs(engine, raw)["primitives"]
        engine.iterate()
        assert engine.obs_norm.stats["state"].count == count + 64
        after = engine.policy.parameter_groups()["primitives"]
        assert all(torch.equal(a, b) for a, b in zip(params, after, strict=True))
        assert not torch.equal(before, _outputs(engine, raw)["primitives"])
    finally:
        envs.close()
