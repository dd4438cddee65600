"""Every run committed to the repository (``pretrained/``, ``results/``, ``benchmarks/results/``) reads with today's
hatrl: its ``config.json`` builds its policy, and where its checkpoint is committed (the packed pretrainings) that
checkpoint loads, with ``strict=True``, into it, the run acts, and a transfer starts from it. The networks keep
their parameters' names and shapes, and no committed config names a removed option (they were re-stamped:
``tools/restamp_removed_options.py``)."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from hatrl.agent import load_agent
from hatrl.config import PPOConfig, TrainConfig
from hatrl.evaluation import run_episodes
from hatrl.experiments.jobs import task_id
from hatrl.experiments.scales import SCALES
from hatrl.methods import METHODS, get_method
from hatrl.runs import CHECKPOINT, load_checkpoint, read_config
from hatrl.train import train
from hatrl.vec import make_vector_env

ROOT = Path(__file__).resolve().parents[1]
RUNS = sorted(p.parent for top in ("pretrained", "results") for p in (ROOT / top).rglob("checkpoint.pt"))


def test_the_committed_pretrained_runs_are_found():
    methods = {read_config(run).method for run in RUNS}
    assert {"gaussian", "hat", "mcp"} <= methods, RUNS


@pytest.mark.parametrize("run", RUNS, ids=[str(r.relative_to(ROOT)) for r in RUNS])
def test_a_committed_checkpoint_loads_strictly_into_the_rebuilt_policy(run: Path):
    cfg = read_config(run)
    transfer = cfg.init_from is not None
    method = get_method(cfg.method, transfer=transfer)
    ckpt = load_checkpoint(run)
    torch.manual_seed(cfg.seed)
    policy = method.make_policy(ckpt["observation_space"], ckpt["action_space"], dict(cfg.policy_kwargs),
                                method.resolve_kwargs(cfg.method_kwargs, transfer))
    saved = ckpt["engine"]["policy"]
    assert list(policy.state_dict()) == list(saved)
    policy.load_state_dict(saved, strict=True)
    assert all(torch.equal(v, saved[k]) for k, v in policy.state_dict().items())


def _run_configs() -> dict[str, Path]:
    """One committed run directory per distinct (task, method, transfer, policy_kwargs, method_kwargs); every
    committed run config reads (a config.json without a ``config`` is not a run's)."""
    out: dict[str, Path] = {}
    for top in ("pretrained", "results", "benchmarks/results"):
        for f in sorted((ROOT / top).rglob("config.json")):
            if "config" not in json.loads(f.read_text()):
                continue
            cfg = read_config(f.parent)
            key = json.dumps([cfg.task, cfg.env_kwargs, cfg.method, cfg.init_from is not None, cfg.policy_kwargs,
                              cfg.method_kwargs], sort_keys=True)
            out.setdefault(key, f.parent)
    return out


CONFIGS = _run_configs()


@pytest.mark.parametrize("run", list(CONFIGS.values()), ids=[str(r.relative_to(ROOT)) for r in CONFIGS.values()])
def test_a_committed_run_config_builds_its_policy(run: Path):
    """The ``policy_kwargs`` (and ``method_kwargs``) saved in a run's config.json keep building its policy: their
    names stay the policies' settings."""
    cfg = read_config(run)
    transfer = cfg.init_from is not None
    method = get_method(cfg.method, transfer=transfer)
    env = gym.make(cfg.task, **cfg.env_kwargs)
    try:
        policy = method.make_policy(env.observation_space, env.action_space, dict(cfg.policy_kwargs),
                                    method.resolve_kwargs(cfg.method_kwargs, transfer))
    finally:
        env.close()
    assert sum(p.numel() for p in policy.parameters()) > 0


TARGETS = {task_id(src): task_id(dst) for scale in SCALES.values() for src, dst in scale.comparison_pairs}
"""Where each source task transfers to in the experiments (the committed ant pretrainings: TransAntContinuousGoal)."""


@pytest.mark.parametrize("run", RUNS, ids=[str(r.relative_to(ROOT)) for r in RUNS])
def test_a_committed_checkpoint_acts_and_a_transfer_starts_from_it(run: Path, tmp_path: Path):
    """``load_agent`` loads it and acts a few steps on its task; then one update of a transfer from it, by the
    method that transfers from its own method (finetune from the flat policy), on the task its experiments transfer
    it to: the primitives HAT and MCP keep are the committed ones after it (HAT's first phase trains the gating, MCP
    never trains them)."""
    cfg = read_config(run)
    envs = make_vector_env(cfg.task, 1, "sync", cfg.env_kwargs)
    try:
        res = run_episodes(load_agent(run, envs), envs, episodes=1, seed=0, deterministic=True, max_steps=20)
    finally:
        envs.close()
    assert res["length_mean"] == 20 and np.isfinite(res["return_mean"])

    method = cfg.method if cfg.method in METHODS and METHODS[cfg.method].transfer_init else \
        next(m.name for m in METHODS.values() if m.transfer_init and cfg.method in m.transfer_from)
    tcfg = TrainConfig(task=TARGETS.get(cfg.task, cfg.task), method=method, init_from=str(run), total_steps=64,
                       seed=0, tensorboard=False, ppo=PPOConfig(n_steps=64, n_epochs=1, minibatch_size=32))
    out = train(tcfg, tmp_path / "transfer", progress=False)
    moved = torch.load(out / CHECKPOINT, weights_only=False)
    assert moved["engine"]["counters"]["update_idx"] == 1
    source, target = load_checkpoint(run)["engine"]["policy"], moved["engine"]["policy"]
    kept = [k for k in source if k.startswith("primitives.")] if method in ("hat", "mcp") else []
    assert all(torch.equal(source[k], target[k]) for k in kept) and (kept or method not in ("hat", "mcp"))
