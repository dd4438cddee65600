"""Every checkpoint committed to the repository (``pretrained/``, ``results/``) loads, with ``strict=True``, into the
policy its run's ``config.json`` builds today: the networks keep their parameters' names and shapes."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import pytest
import torch

from hatrl.errors import HatrlError
from hatrl.methods import get_method
from hatrl.runs import load_checkpoint, read_config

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
    """One committed run directory per distinct (task, method, transfer, policy_kwargs, method_kwargs)."""
    out: dict[str, Path] = {}
    for top in ("pretrained", "results", "benchmarks/results"):
        for f in sorted((ROOT / top).rglob("config.json")):
            try:
                cfg = read_config(f.parent)
            except HatrlError:  # a config.json of something else than a run
                continue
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
