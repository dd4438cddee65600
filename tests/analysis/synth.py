"""Synthetic results directories: manifests, config.json and progress.csv written by hand, so the report's
numbers can be checked against values computed by hand (no training)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

N_STEPS = 100
UPDATES = 20
KEYS = {"HAT": "hat", "MCP": "mcp", "Finetune": "finetune", "Scratch": "scratch", "Option-Critic": "option-critic",
        "MLSH": "mlsh", "HAT w/o DR": "hat-no-dr", "HAT w/o UR": "hat-no-ur", "HAT w/o DR, UR": "hat-no-dr-ur"}
"""An arm's method key from its label, unless it gives one ("method"); "HAT P=5" and the like are ``hat``."""


def write_run(out: Path, run_id: str, returns: list[float] | np.ndarray, task: str = "hatrl/Toy-v0",
              method: str = "gaussian", skills: list[float] | None = None) -> None:
    """A finished run of ``len(returns)`` updates of N_STEPS env steps with these episode returns (and, given,
    these ``episode_skill_mean`` values)."""
    d = out / run_id
    d.mkdir(parents=True, exist_ok=True)
    cfg = {"task": task, "method": method, "total_steps": N_STEPS * len(returns), "seed": 0, "n_envs": 1,
           "ppo": {"n_steps": N_STEPS}}
    (d / "config.json").write_text(json.dumps({"config": cfg}))
    with open(d / "progress.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["update", "env_steps", "episodes", "episode_return_mean"]
                   + (["episode_skill_mean"] if skills is not None else []))
        for i, r in enumerate(returns, start=1):
            w.writerow([i, i * N_STEPS, i, "" if r is None else r]
                       + ([skills[i - 1]] if skills is not None else []))


def flat_then(final: float, n: int = UPDATES) -> list[float]:
    """A curve rising linearly to ``final`` over the first half, then flat at ``final`` (final return = final)."""
    half = n // 2
    return [final * (i + 1) / half for i in range(half)] + [final] * (n - half)


def write_experiment(out: Path, name: str, arms: list[dict], seeds: int) -> None:
    """Manifest + runs. Each arm: {"panel", "label", "finals": [per seed], "skills"?: [per seed: the final
    ``episode_skill_mean``], "x"?, "rollouts"?: {kind: [per seed]},
    "source"?, "pretrain_finals"?: [per seed] (a pretraining run per seed on ``source``), "pretrain_method"?,
    "shared_pretrain"? (every seed starts from seed 0's pretraining), "method"? (the key; default from the label,
    :data:`KEYS`)}."""
    series = []
    for a in arms:
        seeds_map = {}
        for s in range(seeds):
            rid = f"runs/{name}/{a['panel']}/{a['label'].replace(' ', '_')}/{a.get('x', '')}/seed{s}"
            if s < len(a["finals"]):
                write_run(out, rid, flat_then(a["finals"][s]),
                          skills=flat_then(a["skills"][s]) if "skills" in a else None)
            ro = {}
            for kind, per_seed in a.get("rollouts", {}).items():
                jid = f"rollouts/{kind}/{rid}"
                if s < len(per_seed):
                    (out / jid).mkdir(parents=True, exist_ok=True)
                    (out / jid / "rollout.json").write_text(json.dumps(per_seed[s]))
                ro[kind] = jid
            pid = None
            if a.get("source"):
                pid = f"runs/pretrain/{a['source']}/{a['label'].lower()}/{a.get('x', '')}/seed{s}"
                if a.get("shared_pretrain"):  # every seed from seed 0's pretraining (Scale.pretrain_seed)
                    pid = pid.rsplit("/", 1)[0] + "/seed0"
                write_run(out, pid, flat_then(a["pretrain_finals"][0 if a.get("shared_pretrain") else s]))
            seeds_map[str(s)] = {"run": rid, "pretrain": pid, "rollouts": ro}
        key = a.get("method", KEYS.get(a["label"], a["label"].split(" P=")[0].lower()))
        series.append({"panel": a["panel"], "label": a["label"], "method": key,
                       "pretrain_method": a.get("pretrain_method", a["label"].lower()) if a.get("source") else None,
                       "transfer_method": None,
                       "source": a.get("source"),
                       "target": a.get("target", a["panel"]), "x": a.get("x"), "pretrain_steps": 0,
                       "transfer_steps": N_STEPS * UPDATES, "seeds": seeds_map})
    d = out / "experiments"
    d.mkdir(parents=True, exist_ok=True)
    (d / f"{name}.json").write_text(json.dumps({
        "experiment": name, "figure": "Fig. X", "title": name, "description": "synthetic",
        "scale": {"name": "synthetic", "seeds": seeds, "pretrain_steps": 0, "transfer_steps": N_STEPS * UPDATES},
        "series": series}))
