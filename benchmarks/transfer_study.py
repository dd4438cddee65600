"""Which transfer settings let each method's transfer learn fastest on the ant pair? Skill curves of transfers.

Each *candidate* is one arm's transfer from a committed pretraining (``pretrained/ant/...``) to
TransAntContinuousGoal (goals behind the ant) with the standard scale's PPO plus a few overrides: a learning rate
of the gating's own (``--group-lr``), the transfer's lr as a whole, the gating's initialization, the exploration
noise, the alternation period, the critic kept or fresh. Every run evaluates its deterministic policy on 10 fresh
episodes every ``EVAL_EVERY`` updates (``evals.jsonl``: the skill curve, ~50k env steps apart); the skill is goals
reached per 1000-step episode, never the return.

Fairness: every arm (HAT, MCP, Finetune, Scratch, Option-Critic, MLSH) gets the same grid over its own learning
rate(s), and every run uses **tuning seeds** (100+) that the comparison's seeds (0-4) never use. Option-Critic's and
MLSH's candidates wait for their seed-1 pretrainings to be packed (``PRETRAIN_HOW``); the default run skips them
until then, naming one of them is refused with the command that makes it.

Runs are resumable: a run directory that holds a run is continued with ``--resume`` (a finished one is skipped),
so stopping this script and starting it again loses at most the updates since each run's last checkpoint. The run
directories (checkpoints) are git-ignored under ``runs/transfer_study``; what the project keeps is copied under
``benchmarks/results/transfer_study/`` as each run finishes (config, evals, a thinned progress.csv).

    nohup nice -n 19 .venv/bin/python benchmarks/transfer_study.py --jobs 2 > runs/transfer_study.log 2>&1 &
    python benchmarks/transfer_study.py --list                 # the candidates and what is done
    python benchmarks/transfer_study.py --summarize-only       # re-read the kept results, train nothing

Writes ``benchmarks/results/transfer_study.md`` (table: goals at fixed steps, the first evaluation with a goal per
episode, the training return; then the comparison's own seeds before and after the study, read from
``--comparison``, default ``results/standard``), ``transfer_study.csv`` (every evaluation of every run) and
``transfer_study.png``.
Everything from the results file's "## Findings" heading on is kept when it is rewritten.
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import json
import os
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results"
KEPT = RESULTS / "transfer_study"
NAME = "transfer_study"
FINDINGS = "## Findings"
TARGET = "hatrl/TransAntContinuousGoal-v0"
EVAL_EVERY = 98  # updates of 512 env steps: 50,176 env steps; 196 updates ~ 100k, 490 ~ 250k
EVAL_EPISODES = 10
STANDING = 1100.0
"""Training return above which the ant has left the standing level: standing earns ~950 (survival 1000 minus
control), one goal ~110 more (100 of progress, 10 for reaching it)."""

STANDARD_PPO = {"n_steps": 512, "minibatch_size": 32, "lr": 2e-5, "gamma": 0.98, "gae_lambda": 0.8,
                "clip_coef": 0.1, "max_grad_norm": 0.6, "vf_coef": 0.677, "kernels": "numpy"}
"""The standard scale's PPO (``hatrl.experiments.scales.CALIBRATED_PPO`` with its 512 steps): every candidate's
base. Kept here as data so the study's results stay readable if the scale's settings change."""
SOURCES = {"hat": ("pretrained/ant/hat", "pretrained/ant/seed3/hat"),
           "mcp": ("pretrained/ant/mcp", "pretrained/ant/seed3/mcp"),
           "finetune": ("pretrained/ant/flat", "pretrained/ant/seed3/flat"),
           "option-critic": ("pretrained/ant/seed1/option-critic",), "mlsh": ("pretrained/ant/seed1/mlsh",)}
"""Each arm's committed pretrainings: seed 0's and seed 3's. Tuning seed 100 + i transfers from the
(i mod 2)-th: seeds 100 and 102 from seed 0's, 101 and 103 from seed 3's (transfers of one pretraining differ in
their transfer seed). Option-Critic and MLSH: seed 1's, once it is pretrained and packed (:data:`PRETRAIN_HOW`; their
seed-0 runs of 2026-12-19 were kept as results only, Option-Critic's, or lost unfinished, MLSH's)."""
PRETRAIN_HOW = ("hatrl experiment comparison --scale standard-v1 --tasks TransAntContinuousGoal --methods {method} "
                "--only-phases pretrain --only-seeds 1 --out runs/standard, then hatrl pack "
                "runs/standard/runs/pretrain/AntContinuousGoal/{method}-.../2M/seed1 {source}")
"""How a missing source is made: the standard sweep's own seed-1 pretraining, packed where :data:`SOURCES` says."""
SCRATCH_POLICY = {"hidden": [256, 256], "activation": "relu", "log_std_init": -2.0}
TUNING_SEEDS = (100, 101, 102, 103)


@dataclass(frozen=True)
class Candidate:
    name: str
    arm: str  # hat, mcp, finetune, scratch, option-critic, mlsh
    ppo: dict[str, Any] = field(default_factory=dict)
    method_kwargs: dict[str, Any] = field(default_factory=dict)
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    """Overrides of the source's policy kwargs (a transfer builds its kept networks as the source's)."""
    why: str = ""
    source: str | None = None
    """Whose pretraining the arm transfers from (a key of :data:`SOURCES`; None: the arm's own)."""
    source_mean_gates: bool = False
    """Start the fresh gating at the source gating's average blend (``gating_init_weights`` from
    :func:`source_mean_weights`) instead of every gate at ``gating_init_weight``."""


def _c(name: str, arm: str, why: str, **kw: Any) -> Candidate:
    return Candidate(name, arm, why=why, **kw)


CANDIDATES: dict[str, Candidate] = {c.name: c for c in (
    # Each arm's own learning rate(s), the same grid size for every arm: 3 values.
    _c("hat-base", "hat", "the standard scale's transfer (every group at 2e-5)"),
    _c("hat-glr2e-4", "hat", "the fresh gating at 10x", ppo={"group_lr": {"gating": 2e-4}}),
    _c("hat-glr1e-3", "hat", "the fresh gating at 50x", ppo={"group_lr": {"gating": 1e-3}}),
    _c("mcp-base", "mcp", "the standard scale's transfer"),
    _c("mcp-glr2e-4", "mcp", "the fresh gating at 10x", ppo={"group_lr": {"gating": 2e-4}}),
    _c("mcp-glr1e-3", "mcp", "the fresh gating at 50x", ppo={"group_lr": {"gating": 1e-3}}),
    _c("finetune-base", "finetune", "the standard scale's transfer"),
    _c("finetune-lr6e-5", "finetune", "every weight at 3x", ppo={"lr": 6e-5}),
    _c("finetune-lr2e-4", "finetune", "every weight at 10x", ppo={"lr": 2e-4}),
    _c("scratch-base", "scratch", "the standard scale's Scratch"),
    _c("scratch-lr6e-5", "scratch", "3x", ppo={"lr": 6e-5}),
    _c("scratch-lr2e-4", "scratch", "10x", ppo={"lr": 2e-4}),
    # HAT's other levers, each at the better gating lr once it is known (2e-4 until then).
    _c("hat-glr2e-4-clr2e-4", "hat", "the fresh critic at 10x too",
       ppo={"group_lr": {"gating": 2e-4, "critic": 2e-4}}),
    _c("hat-glr2e-4-keepcritic", "hat", "the source's critic kept", ppo={"group_lr": {"gating": 2e-4}},
       method_kwargs={"keep_critic": True}),
    # The critic kept (the source's, trained on the source task's returns), for both composite arms and at
    # every gating rate: Finetune keeps its critic by definition (every parameter), HAT and MCP did not.
    _c("hat-keepcritic", "hat", "the source's critic kept", method_kwargs={"keep_critic": True}),
    _c("hat-glr1e-3-keepcritic", "hat", "the source's critic kept, the gating at 50x",
       ppo={"group_lr": {"gating": 1e-3}}, method_kwargs={"keep_critic": True}),
    _c("mcp-keepcritic", "mcp", "the source's critic kept", method_kwargs={"keep_critic": True}),
    _c("mcp-glr2e-4-keepcritic", "mcp", "the source's critic kept, the gating at 10x",
       ppo={"group_lr": {"gating": 2e-4}}, method_kwargs={"keep_critic": True}),
    _c("mcp-glr1e-3-keepcritic", "mcp", "the source's critic kept, the gating at 50x",
       ppo={"group_lr": {"gating": 1e-3}}, method_kwargs={"keep_critic": True}),
    # Finetune's best lr (6e-5, 3x) given to HAT's primitives and critic too, beside its gating's 10x: every weight
    # a transfer trains gets the rate that served Finetune's, so neither arm is tuned further than the other.
    _c("hat-lr6e-5-glr2e-4-keepcritic", "hat", "the critic kept, primitives and critic at 3x, the gating at 10x",
       ppo={"lr": 6e-5, "group_lr": {"gating": 2e-4}}, method_kwargs={"keep_critic": True}),
    _c("mcp-lr6e-5-keepcritic", "mcp", "the critic kept, gating and critic at 3x (Finetune's best rate)",
       ppo={"lr": 6e-5}, method_kwargs={"keep_critic": True}),
    _c("hat-glr2e-4-gain0.01", "hat", "the fresh gating starts uniform (logits ~ their bias)",
       ppo={"group_lr": {"gating": 2e-4}}, policy_kwargs={"gating_init_gain": 0.01}),
    _c("hat-steps5", "hat", "the paper's period: 5 gradient steps per phase, inside each update",
       method_kwargs={"period": 5, "period_unit": "step"}),
    _c("hat-glr2e-4-steps5", "hat", "5 gradient steps per phase, the gating at 10x",
       ppo={"group_lr": {"gating": 2e-4}}, method_kwargs={"period": 5, "period_unit": "step"}),
    _c("hat-glr2e-4-ent", "hat", "an entropy bonus of 0.01 (exploration)",
       ppo={"group_lr": {"gating": 2e-4}, "ent_coef": 0.01}),
    _c("hat-lr2e-4", "hat", "every group at 10x (the earlier probe's setting)", ppo={"lr": 2e-4}),
    # The adopted transfer (the critic kept, the gating at 10x) with one more lever each: where the fresh gating
    # starts (the source gating's average blend; near one-hot gates that vary with (s, g)) and the exploration.
    _c("hat-glr2e-4-keepcritic-meangates", "hat", "adopted + the fresh gating starts at the source's average blend",
       ppo={"group_lr": {"gating": 2e-4}}, method_kwargs={"keep_critic": True}, source_mean_gates=True),
    # The control of the one above: every gate at the source's mean level (0.08, the mean of both sources' logged
    # weights), in equal proportions. The mean blend starts the gates low as well, where sigmoid is near exp and
    # d log w / d logit = 1 - w is ~0.9 instead of 0.5: this tells the blend from the level.
    _c("hat-glr2e-4-keepcritic-lowgates", "hat", "adopted + every fresh gate at 0.08 (the average blend's level, "
       "equal proportions)", ppo={"group_lr": {"gating": 2e-4}}, method_kwargs={"keep_critic": True},
       policy_kwargs={"gating_init_weights": [0.08] * 8}),
    _c("hat-glr2e-4-keepcritic-gain4", "hat", "adopted + near one-hot fresh gates (output gain 4)",
       ppo={"group_lr": {"gating": 2e-4}}, method_kwargs={"keep_critic": True},
       policy_kwargs={"gating_init_gain": 4.0}),
    _c("hat-glr2e-4-keepcritic-ent", "hat", "adopted + an entropy bonus of 0.01 (exploration)",
       ppo={"group_lr": {"gating": 2e-4}, "ent_coef": 0.01}, method_kwargs={"keep_critic": True}),
    _c("hat-glr2e-4-keepcritic-meangates-ent", "hat", "adopted + the source's average blend + an entropy bonus of "
       "0.01", ppo={"group_lr": {"gating": 2e-4}, "ent_coef": 0.01}, method_kwargs={"keep_critic": True},
       source_mean_gates=True),
    # The alternation's period at the adopted settings (blend start included), in both units: the paper's
    # "gradient steps before switching" (minibatch steps inside each update) and ours, PPO updates (P = 5 adopted).
    *[_c(f"hat-adopted-{unit}{p}", "hat",
         f"adopted (blend start) + period {p} {'PPO updates' if unit == 'p' else 'gradient steps'}",
         ppo={"group_lr": {"gating": 2e-4}}, source_mean_gates=True,
         method_kwargs={"keep_critic": True, "period": p, "period_unit": "update" if unit == "p" else "step"})
      for unit, p in (("p", 1), ("p", 20), ("steps", 1), ("steps", 5), ("steps", 20))],
    # MCP's adopted transfer (the critic kept) with the same levers: whatever is adopted for HAT's gating is tried
    # on MCP's, the other arm with a fresh gating.
    _c("mcp-keepcritic-meangates", "mcp", "adopted + the fresh gating starts at the source's average blend",
       method_kwargs={"keep_critic": True}, source_mean_gates=True),
    _c("mcp-keepcritic-gain4", "mcp", "adopted + near one-hot fresh gates (output gain 4)",
       method_kwargs={"keep_critic": True}, policy_kwargs={"gating_init_gain": 4.0}),
    _c("mcp-keepcritic-ent", "mcp", "adopted + an entropy bonus of 0.01 (exploration)",
       ppo={"ent_coef": 0.01}, method_kwargs={"keep_critic": True}),
    # Option-Critic (its transfer trains every parameter, as Finetune's) and MLSH (its transfer trains the master
    # alone): each gets the grid the others got over its own learning rate, 3 values.
    _c("option-critic-base", "option-critic", "the standard scale's transfer (every weight at 2e-5)"),
    _c("option-critic-lr6e-5", "option-critic", "every weight at 3x", ppo={"lr": 6e-5}),
    _c("option-critic-lr2e-4", "option-critic", "every weight at 10x", ppo={"lr": 2e-4}),
    _c("mlsh-base", "mlsh", "the standard scale's transfer (the fresh master at 2e-5)"),
    _c("mlsh-lr2e-4", "mlsh", "the fresh master at 10x", ppo={"lr": 2e-4}),
    _c("mlsh-lr1e-3", "mlsh", "the fresh master at 50x", ppo={"lr": 1e-3}),
    # Whose primitives: HAT's transfer from MCP's pretraining (no DR, no UR), whose primitives walk under any fixed
    # blend where HAT's barely move (benchmarks/results/primitive_walks.md).
    _c("hat-from-mcp", "hat", "HAT's transfer from MCP's primitives (the ablation's HAT w/o DR, UR)",
       source="mcp"),
)}


def run_dir(runs: Path, cand: str, seed: int) -> Path:
    return runs / cand / f"seed{seed}"


def _source(c: Candidate, seed: int) -> Path | None:
    if c.arm == "scratch":
        return None
    sources = SOURCES[c.source or c.arm]
    return ROOT / sources[(seed - TUNING_SEEDS[0]) % len(sources)]


def source_mean_weights(src: Path) -> list[float]:
    """The source gating's average weight per primitive, as ``gating_start="source-blend"`` starts a transfer's
    fresh gates (:func:`hatrl.methods.hat.source_gate_blend`: its logged ``hat/weight_i``, the last updates'
    mean), rounded for the command line."""
    from hatrl.methods.hat import source_gate_blend

    try:
        blend = source_gate_blend(src)
    except ValueError:
        raise ValueError(f"{src}/progress.csv logs no gate weights (hat/weight_i): not a composite's "
                         "pretraining") from None
    return [round(w, 6) for w in blend]


def _missing_source(c: Candidate) -> str | None:
    """The first of the candidate's source pretrainings that is not a run directory, or None."""
    if c.arm == "scratch":
        return None
    need = ("config.json", "progress.csv") if c.source_mean_gates else ("config.json",)
    return next((src for src in SOURCES[c.source or c.arm] if not all((ROOT / src / f).exists() for f in need)),
                None)


def src_cfg_envs(c: Candidate, seed: int) -> int:
    """The envs of a candidate's run, stated so that no preset's count changes it: its source's (a transfer), 1
    (Scratch, as every Scratch run of the study was made)."""
    src = _source(c, seed)
    return 1 if src is None else int(json.loads((src / "config.json").read_text())["config"].get("n_envs", 1))


def train_cmd(c: Candidate, seed: int, steps: int, out: Path) -> list[str]:
    # Every candidate states the values the presets' transfer tables would otherwise fill (the standard preset
    # adopts the study's choice, src/hatrl/presets.toml): a base candidate stays the pretraining's PPO and the
    # methods' defaults, whatever the presets say today (the values equal what its runs recorded).
    ppo = {**STANDARD_PPO, "group_lr": {}, **c.ppo} if c.arm in ("hat", "mcp") else {**STANDARD_PPO, **c.ppo}
    method_kwargs = ({"keep_critic": False, "gating_start": "uniform", **c.method_kwargs} if c.arm in ("hat", "mcp")
                     else c.method_kwargs)
    exe = [sys.executable, "-m", "hatrl.cli"]
    common = ["--task", TARGET, "--steps", str(steps), "--seed", str(seed), "--out", str(out), "--quiet",
              "--n-envs", str(src_cfg_envs(c, seed)),
              "--eval-every", str(EVAL_EVERY), "--eval-episodes", str(EVAL_EPISODES), "--tensorboard", "false"]
    for k, v in ppo.items():
        common += [f"--{k.replace('_', '-')}", json.dumps(v) if isinstance(v, dict) else str(v)]
    if method_kwargs:
        common += ["--method-kwargs", json.dumps(method_kwargs)]
    src = _source(c, seed)
    if src is None:
        return [*exe, "train", "--method", "gaussian", "--policy-kwargs", json.dumps(SCRATCH_POLICY), *common]
    extra = {**c.policy_kwargs, **({"gating_init_weights": source_mean_weights(src)} if c.source_mean_gates else {})}
    if extra:
        pk = {**json.loads((src / "config.json").read_text())["config"]["policy_kwargs"], **extra}
        common += ["--policy-kwargs", json.dumps(pk)]
    return [*exe, "transfer", "--from", str(src), "--method", c.arm, *common]


def _updates_done(d: Path) -> int:
    p = d / "progress.csv"
    if not p.exists():
        return 0
    with p.open() as f:
        return max(0, sum(1 for _ in f) - 1)


KEPT_COLUMNS = ("update", "env_steps", "episode_return_mean", "approx_kl", "entropy", "explained_variance", "phase",
                "sps")
"""The progress.csv columns a kept run keeps (and every ``hat/weight_*``)."""


def keep(d: Path, dest: Path, columns: tuple[str, ...] = KEPT_COLUMNS,
         files: dict[Path, str] | None = None) -> None:
    """Copy what the project keeps of a finished run: config, evaluations, a thinned progress.csv (``columns`` and
    the gating's weights). ``files``: more files to copy, by their path and the name the copy gets."""
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("config.json", "evals.jsonl"):
        if (d / name).exists():
            shutil.copy2(d / name, dest / name)
    for src, name in (files or {}).items():
        if src.exists():
            shutil.copy2(src, dest / name)
    with (d / "progress.csv").open() as f:
        rows = list(csv.DictReader(f))
    cols = [k for k in rows[0] if k in columns or k.startswith("hat/weight_")]
    with (dest / "progress.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{float(r[k]):.6g}" if r[k] not in ("", "nan") and k != "phase" else r[k])
                        for k in cols})


def run_one(c: Candidate, seed: int, steps: int, runs: Path) -> str:
    out = run_dir(runs, c.name, seed)
    need = steps // STANDARD_PPO["n_steps"]
    if _updates_done(out) >= need:
        keep(out, KEPT / c.name / f"seed{seed}")
        return f"{c.name} seed {seed}: done"
    cmd = train_cmd(c, seed, steps, out)
    if (out / "config.json").exists():
        cmd.append("--resume")
    out.parent.mkdir(parents=True, exist_ok=True)
    with (out.parent / f"seed{seed}.log").open("a") as log:
        rc = subprocess.run(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                            env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}).returncode
    if rc == 0:
        keep(out, KEPT / c.name / f"seed{seed}")
    return f"{c.name} seed {seed}: {'finished' if rc == 0 else f'failed ({rc}), see {out.parent}/seed{seed}.log'}"


# ---------------------------------------------------------------- summary

MARKS = (50_176, 100_352, 150_528, 200_704, 250_880, 501_760, 1_003_520)


def read_run(d: Path) -> dict[str, Any]:
    """A kept run's evaluations (``evals.jsonl``, in order) and progress rows."""
    evals = [json.loads(line) for line in (d / "evals.jsonl").read_text().splitlines() if line.strip()] \
        if (d / "evals.jsonl").exists() else []
    with (d / "progress.csv").open() as f:
        prog = list(csv.DictReader(f))
    return {"evals": evals, "progress": prog}


def read_kept() -> list[dict[str, Any]]:
    """One row per (candidate, seed) in ``KEPT``: its evaluations and training-return curve."""
    return [{"cand": d.parent.name, "seed": int(d.name[4:]), **read_run(d)} for d in sorted(KEPT.glob("*/seed*"))]


def _goals(ev: dict[str, Any]) -> float:
    return float(ev["info_at_end_mean"]["goals_reached"])


def _row_summary(r: dict[str, Any]) -> dict[str, Any]:
    by_steps = {int(e["env_steps"]): _goals(e) for e in r["evals"]}
    first_goal = next((s for s, g in sorted(by_steps.items()) if g >= 1.0), None)
    ret = [(int(float(p["env_steps"])), float(p["episode_return_mean"])) for p in r["progress"]
           if p["episode_return_mean"] not in ("", "nan")]
    left = _left_standing(r["progress"])  # the first of 10 consecutive rows (~5k env steps) above STANDING
    kl = [float(p["approx_kl"]) for p in r["progress"][:196] if p["approx_kl"] not in ("", "nan")]
    return {"goals": by_steps, "first_goal": first_goal, "left_standing": left,
            "kl100k": sum(kl) / len(kl) if kl else float("nan"), "steps": ret[-1][0] if ret else 0}


STANDARD_DIR = ROOT / "results" / "standard"
_T = "transfer/TransAntContinuousGoal"
_HAT_SRC = ("from-AntContinuousGoal.hat-critic_activationrelu-critic_hidden256x256-gating_init_gain1-"
            "gating_normalizedtrue"
            "-log_std_init-1.307-state_dependent_stdfalse.2M")
BEFORE_ARMS = {"HAT": f"{_T}/hat/1M/*", "MCP": f"{_T}/mcp/1M/*", "Finetune": f"{_T}/finetune/1M/*",
               "Scratch": "scratch/TransAntContinuousGoal/*/1M",
               "hat-keep": f"{_T}/hat-keep_gatingtrue-keep_goal_normtrue/1M/*"}
"""Each arm's runs in the standard comparison before this study (every transfer at its pretraining's PPO), as
globs of the directory above ``seed<N>`` under a results directory's ``runs/``."""
AFTER_ARMS = {"HAT": f"{_T}/hat-gating_startsource-blend-keep_critictrue-group_lr.gating0.0002/1M/*",
              "HAT, uniform fresh gates": f"{_T}/hat-keep_critictrue-group_lr.gating0.0002/1M/*",
              "MCP": f"{_T}/mcp-keep_critictrue/1M/*", "Finetune": f"{_T}/finetune-lr6e-05/1M/*",
              "Scratch": "scratch/TransAntContinuousGoal/*/1M",
              "hat-keep": f"{_T}/hat-keep_critictrue-keep_gatingtrue-keep_goal_normtrue-group_lr.gating0.0002/1M/*"}
"""The same arms at the settings this study adopted (``presets.toml``'s ``[standard.transfer.*]``; Scratch has no
transfer setting: its runs are the same). "HAT, uniform fresh gates" is the variant ``hat-uniform``: HAT's adopted
settings before the source-blend start."""
AT_250K = 250_880  # the update (490 of 512 env steps) nearest 250k


def _left_standing(prog: list[dict[str, str]]) -> int | None:
    ret = [(int(float(p["env_steps"])), float(p["episode_return_mean"])) for p in prog
           if p["episode_return_mean"] not in ("", "nan")]
    return next((ret[i][0] for i in range(len(ret) - 9) if all(v > STANDING for _, v in ret[i:i + 10])), None)


def _arm_seeds(root: Path, pattern: str) -> list[dict[str, Any]]:
    """Per finished seed of one arm under ``root`` (a results directory): when its training return left the
    standing level, its training return and training episodes' goals at 250k, its deterministic goals at 1M."""
    out = []
    for f in sorted((root / "runs").glob(f"{pattern}/seed*/progress.csv")):
        run = f.parent.relative_to(root)
        ev = root / "rollouts" / "evaluate" / "episodes10" / run.relative_to("runs") / "rollout.json"
        if not ev.exists():  # not finished (the evaluation follows the run)
            continue
        with f.open() as fh:
            prog = list(csv.DictReader(fh))
        at = next((p for p in prog if int(float(p["env_steps"])) == AT_250K), {})
        skill = at.get("episode_skill_mean", "")
        out.append({"seed": int(f.parent.name[4:]), "left": _left_standing(prog),
                    "ret250": float(at.get("episode_return_mean") or "nan"),
                    "goals250": float(skill) if skill not in ("", None) else float("nan"),
                    "goals1m": _goals(json.loads(ev.read_text()))})
    return out


def _mean_ci(xs: list[float], digits: int = 1) -> str:
    """The report's "mean [95% bootstrap CI]" (:class:`hatrl.analysis.stats.Summary`), "–" without a value."""
    from hatrl.analysis.stats import Summary

    summary = Summary.of(xs)
    return summary.fmt(digits) if summary.n else "–"


def comparison_table(root: Path = STANDARD_DIR) -> str:
    """The comparison's seeds before and after the study, per arm: deterministic goals at 1M (mean [95% bootstrap
    CI] across seeds), the training return at 250k, the training episodes' goals at 250k (logged by runs made
    since ``episode_skill_mean`` was added; the comparison's transfers evaluate the deterministic policy at 1M
    only), and per seed the step the training return left the standing level."""
    lines = ["| settings | arm | seeds | goals @1M (deterministic) | training return @250k | "
             "training episodes' goals @250k | return > 1100 from, per seed |", "|---|---|---:|---|---|---|---|"]
    for label, arms in (("before (the pretraining's PPO)", BEFORE_ARMS), ("after (adopted)", AFTER_ARMS)):
        for arm, pattern in arms.items():
            rows = _arm_seeds(root, pattern)
            if not rows:
                lines.append(f"| {label} | {arm} | 0 | – | – | – | – |")
                continue
            left = ", ".join(f"s{r['seed']} {r['left'] // 1000}k" if r["left"] else f"s{r['seed']} never"
                             for r in rows)
            lines.append(f"| {label} | {arm} | {len(rows)} | {_mean_ci([r['goals1m'] for r in rows])} | "
                         f"{_mean_ci([r['ret250'] for r in rows], 0)} | "
                         f"{_mean_ci([r['goals250'] for r in rows])} | {left} |")
    return "\n".join(lines)


def summarize(comparison: Path = STANDARD_DIR) -> str:
    rows = read_kept()
    with (RESULTS / f"{NAME}.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["candidate", "arm", "seed", "env_steps", "goals_reached", "return_mean"])
        for r in rows:
            arm = CANDIDATES[r["cand"]].arm if r["cand"] in CANDIDATES else ""
            for e in r["evals"]:
                w.writerow([r["cand"], arm, r["seed"], e["env_steps"], f"{_goals(e):.3g}",
                            f"{e['return_mean']:.6g}"])
    marks = [m for m in MARKS if any(m in _row_summary(r)["goals"] for r in rows)] or list(MARKS[:5])
    head = ["candidate", "arm", "seed", "what", *[f"goals @{m // 1000}k" for m in marks],
            "first eval >= 1 goal", "return > 1100 from", "approx-KL, first 100k"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in sorted(rows, key=lambda r: (list(CANDIDATES).index(r["cand"]) if r["cand"] in CANDIDATES else 99,
                                         r["seed"])):
        s = _row_summary(r)
        c = CANDIDATES.get(r["cand"])
        cells = [r["cand"], c.arm if c else "?", str(r["seed"]), c.why if c else ""]
        cells += [f"{s['goals'][m]:.1f}" if m in s["goals"] else "" for m in marks]
        cells += [f"{s['first_goal'] // 1000}k" if s["first_goal"] else f"never (to {s['steps'] // 1000}k)",
                  f"{s['left_standing'] // 1000}k" if s["left_standing"] else f"never (to {s['steps'] // 1000}k)",
                  f"{s['kl100k']:.4f}"]
        lines.append("| " + " | ".join(cells) + " |")
    _plot(rows)
    md = RESULTS / f"{NAME}.md"
    findings = kept_findings(md)
    text = (f"# Transfer study: TransAntContinuousGoal from the committed ant pretrainings\n\n"
            f"Written by `benchmarks/transfer_study.py` ({dt.date.today()}, {_cpu()}). Goals reached per "
            f"1000-step episode of the deterministic policy, {EVAL_EPISODES} fresh episodes per evaluation, every "
            f"{EVAL_EVERY} updates of 512 env steps. Tuning seeds 100 and 102 (from the seed-0 pretrainings), 101 and "
            f"103 (seed 3's); the comparison's seeds are 0-4. "
            f"Base PPO: the standard scale's (`{json.dumps(STANDARD_PPO)}`). \"return > 1100 from\": the first env "
            f"step from which 10 consecutive training-return rows exceed {STANDING:.0f} (standing earns ~950).\n\n"
            + "\n".join(lines) + "\n\n![skill curves](transfer_study.png)\n\n"
            "## The comparison before and after: its seeds, at 1M and 250k\n\n"
            f"The comparison's seeds (0-4) in "
            f"`{comparison.relative_to(ROOT) if comparison.is_relative_to(ROOT) else comparison}`, "
            "before the study (every transfer at its pretraining's PPO) and at the settings it adopted; mean [95% "
            "bootstrap CI] across the finished seeds. The comparison's transfers evaluate their deterministic policy "
            "at 1M only, so 250k is read from training: the return, and the training episodes' goals where the run "
            "logged them:\n\n" + comparison_table(comparison) + "\n\n" + findings)
    md.write_text(text)
    return text


def kept_findings(md: Path) -> str:
    """What ``md`` holds from its :data:`FINDINGS` heading on (written by hand: kept when a summary rewrites it)."""
    text = md.read_text() if md.exists() else ""
    return text[text.index(FINDINGS):] if FINDINGS in text else ""


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip() + f", {os.cpu_count()} cores"
    except OSError:
        pass
    return f"{os.cpu_count()} cores"


def _plot(rows: list[dict[str, Any]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arms = ["hat", "mcp", "finetune", "scratch"]
    arms += [a for a in ("option-critic", "mlsh") if any(CANDIDATES.get(r["cand"], None) is not None
                                                          and CANDIDATES[r["cand"]].arm == a for r in rows)]
    fig, axes = plt.subplots(1, len(arms), figsize=(4.2 * len(arms), 3.4), sharey=True)
    for ax, arm in zip(axes, arms, strict=True):
        for r in rows:
            c = CANDIDATES.get(r["cand"])
            if not c or c.arm != arm or not r["evals"]:
                continue
            xs = [0] + [int(e["env_steps"]) / 1e3 for e in r["evals"]]
            ys = [0.0] + [_goals(e) for e in r["evals"]]
            ax.plot(xs, ys, marker=".", label=f"{r['cand'].removeprefix(arm + '-')} s{r['seed']}")
        ax.set_title(arm)
        ax.set_xlabel("transfer env steps (k)")
        ax.legend(fontsize=6)
    axes[0].set_ylabel("goals per episode (deterministic)")
    fig.tight_layout()
    fig.savefig(RESULTS / f"{NAME}.png", dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--candidates", default=",".join(CANDIDATES), help="comma-separated (default: all, in order)")
    ap.add_argument("--seeds", default=str(TUNING_SEEDS[0]), help=f"tuning seeds, of {TUNING_SEEDS}")
    ap.add_argument("--steps", type=int, default=250_880, help="env steps per transfer (490 updates: ~250k)")
    ap.add_argument("--jobs", type=int, default=1, help="runs at a time")
    ap.add_argument("--runs", type=Path, default=ROOT / "runs" / NAME)
    ap.add_argument("--summarize-only", action="store_true")
    ap.add_argument("--list", action="store_true", help="the candidates, their commands and what is done")
    ap.add_argument("--comparison", type=Path, default=STANDARD_DIR,
                    help="the results directory whose comparison the page shows before and after (default: "
                         "results/standard; runs/standard for a sweep still running)")
    a = ap.parse_args(argv)
    names = [n.strip() for n in a.candidates.split(",") if n.strip()]
    bad = [n for n in names if n not in CANDIDATES]
    seeds = [int(s) for s in a.seeds.split(",")]
    if bad or not set(seeds) <= set(TUNING_SEEDS) or a.jobs < 1 or a.steps < 512:
        sys.exit(f"transfer_study: unknown candidates {bad} (see --list), seeds outside {TUNING_SEEDS}, --jobs < 1 "
                 f"or --steps < 512")
    missing = {n: src for n in names if (src := _missing_source(CANDIDATES[n]))}
    if missing and a.candidates != ap.get_default("candidates"):
        sys.exit("transfer_study: " + "; ".join(
            f"{n} transfers from {src}, which is not there: make it with "
            + PRETRAIN_HOW.format(method=CANDIDATES[n].source or CANDIDATES[n].arm, source=src)
            for n, src in missing.items()))
    for n in missing:  # the default (every candidate): those whose pretraining is not packed yet wait for it
        print(f"transfer_study: {n} skipped: {missing[n]} is not there yet", file=sys.stderr)
    names = [n for n in names if n not in missing]
    if a.list:
        for n in names:
            for s in seeds:
                d = run_dir(a.runs, n, s)
                cmd = " ".join(train_cmd(CANDIDATES[n], s, a.steps, d))
                kept = _updates_done(KEPT / n / f"seed{s}")
                done = (f"{_updates_done(d)} updates done" if _updates_done(d) or not kept
                        else f"kept ({kept} updates; the run directory is gone)")
                print(f"{n} seed {s}: {done}; {cmd}")
        return
    if not a.summarize_only:
        work = [(CANDIDATES[n], s) for n in names for s in seeds]
        with ThreadPoolExecutor(a.jobs) as pool:
            for fut in as_completed([pool.submit(run_one, c, s, a.steps, a.runs) for c, s in work]):
                print(fut.result(), flush=True)
                summarize(a.comparison)
    print(summarize(a.comparison))


if __name__ == "__main__":
    main()
