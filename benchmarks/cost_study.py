"""Which PPO settings learn as much per env step for less CPU time? Skill curves against env steps and CPU-seconds.

Issue 39, item 2: settings that cost less per env step at the same learning per env step, for the flat policy's
pretraining, HAT's pretraining and HAT's transfer on the ant pair (the paper's budgets stay: 1M transfer steps). The
target: HAT's 2M pretraining and 1M transfer at half today's CPU-seconds per env step, the skill kept. The phases
``mcp-transfer``, ``finetune-transfer`` and ``oc-transfer`` check the settings adopted as standard-v2 on the other
arms' transfers (each from its committed standard-v1 pretrainings, at its standard-v1 transfer settings as the base).

Each *candidate* is one phase's training with today's settings (``base``: the committed standard pretraining's
config, ``pretrained/ant/{flat,hat}/config.json``; for the transfer, the pretraining's PPO with HAT's adopted
transfer settings, ``docs/decisions/transfer-settings.md``) and a few overrides: several envs with the rollout
length, minibatch and learning rate retuned for them, fewer epochs, larger minibatches, a linear learning-rate
schedule, fewer primitives (smaller primitive networks are no candidate: 64- and 128-wide composites learned
clearly slower, ``hatrl.policies.composite_config``). An override must be a real option of ``hatrl train`` (a
``PPOConfig`` or ``TrainConfig`` field, a key of the phase's policy): the table is checked on every start,
``--list`` included.
Every candidate keeps the 512-sample batch, so the evaluations (every ``EVAL_EVERY`` updates: ~50k env steps, 10
deterministic episodes, goals reached per 1000-step episode) fall at the same env steps for every candidate.

CPU-seconds: ``progress.csv`` records the engine's wall clock per update (``rollout_s``, ``update_s``); each
training process's CPU time (user + system, ``os.wait4``) and wall time are recorded beside the run
(``seed<N>.cpu.jsonl``, kept as ``cpu.jsonl``). A run's CPU-seconds are the engine's seconds scaled by its
process's CPU / wall ratio (1 when the process had a core to itself; below when it waited for one), evaluations
and start-up left out. Two runs' CPU-seconds compare only when they ran beside the same load: the machine's
vCPUs share cores, so run a phase in one invocation on an otherwise idle machine, or beside one steady job.

Judging (a screening rule for choosing finalists, not the report's claim test): from 250k env steps on, at every
evaluation, the candidate's mean goals over its seeds must be at least the base's mean minus ``tol = t * s_b *
sqrt(1/n_c + 1/n_b)``, with ``s_b`` the base seeds' own spread (their standard deviation, pooled over those m
evaluations) and ``t`` Student's quantile at ``1 - ALPHA / m`` with ``m (n_b - 1)`` degrees of freedom (Bonferroni
over the m evaluations, the spread estimated): a candidate equal to the base passes about 1 - ALPHA of the time or
more, as checked by simulation with the evaluations' noise independent and fully correlated
(``tests/test_cost_study.py``). A screening rule's power is low at one candidate seed: it catches a candidate much
worse than the base, and a finalist's 3 seeds are what narrow it. The base runs on the three tuning seeds
200-202 (never the comparison's 0-4 nor the transfer study's 100-103), a candidate on seed 200 to screen and on
all three as a finalist.

Runs are resumable (``--resume`` under the hood: rerunning loses at most the updates since each run's last
checkpoint); the run directories are git-ignored under ``runs/cost_study/<phase>/<candidate>/seed<N>``; what the
project keeps (config, evaluations, a thinned progress.csv, the CPU records) is copied under
``benchmarks/results/cost_study/`` as each run finishes.

    # the cheapest first (benchmarks/results/candidate_cost.md: env8-mb128-e5-lr2 and env16-mb128-e5-lr2 reach
    # half of HAT's cost per env step, ~0.52x of the flat policy's), at lr x2, x4, x8 (at x2 the flat policy moved
    # less per update than the base), 8 envs at minibatch 64 and 5 epochs, then two partial savers that compose
    # with them; the base on its three seeds:
    nohup nice -n 19 .venv/bin/python benchmarks/cost_study.py --phase flat --only \
        base,env8-mb128-e5-lr2,env8-mb128-e5-lr4,env8-mb128-e5-lr8,env8-mb64-e5-lr2,e5-lr1.5,env8-mb64 \
        --jobs 1 > runs/cost_study.log 2>&1 &
    # the whole table: the same command without --only
    # then the finalists (e.g. mb64-lr1.4, env8-mb64) on 3 seeds, in each phase (the base's runs are shared):
    python benchmarks/cost_study.py --phase flat --only base,mb64-lr1.4,env8-mb64 --seeds 200,201,202 --jobs 2
    python benchmarks/cost_study.py --phase hat-pretrain --only base,mb64-lr1.4,env8-mb64 --seeds 200,201,202
    python benchmarks/cost_study.py --phase hat-transfer --only base,mb64-lr1.4,env8-mb64 --seeds 200,201,202
    python benchmarks/cost_study.py --list                  # candidates, commands, what is done, the cost estimate
    python benchmarks/cost_study.py --summarize-only        # re-read the kept results, train nothing
    python benchmarks/cost_study.py --smoke                 # every phase's base, 2 tiny updates, into a temp dir

Writes ``benchmarks/results/cost_study.md`` (per phase: CPU-seconds per 1k env steps and their ratio to the base,
goals at 250k / 500k / 1M (/ 2M), the verdict; the candidates; each phase's estimated CPU-hours), ``cost_study.csv``
(every evaluation of every run) and ``cost_study.png`` (per phase, goals against env steps and against
CPU-seconds). Everything from the results file's "## Findings" heading on is kept when it is rewritten.
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import inspect
import json
import math
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:  # run as a script, benchmarks/ is on the path already; imported by a test, not
    sys.path.insert(0, str(HERE))
import transfer_study as ts  # noqa: E402  (its run keeping, reading and evaluation schedule)

ROOT = HERE.parent
NAME = "cost_study"
BATCH = 512
"""Samples per update of every candidate (n_steps x n_envs): the evaluations fall at the same env steps."""
EVAL_STEPS = ts.EVAL_EVERY * BATCH
TUNING_SEEDS = (200, 201, 202)
JUDGE_FROM = 250_000
ALPHA = 0.1
"""Family-wise level of the screening rule: a candidate equal to the base fails it about this often (simulated)."""
KEPT_COLUMNS = (*ts.KEPT_COLUMNS, "rollout_s", "update_s", "lr")
SMOKE = {"steps": 128, "ppo": {"n_steps": 64, "minibatch_size": 32}, "eval_every": 1, "eval_episodes": 1,
         "env_kwargs": {"max_episode_steps": 50}}
"""What ``--smoke`` runs instead of a phase's budget: 2 updates of 64 env steps, one 50-step evaluation after each."""


@dataclass(frozen=True)
class Phase:
    name: str
    task: str
    method: str
    steps: int
    base_run: str
    """The committed run whose config is the base (a transfer: whose PPO it starts from); its progress.csv gives
    the throughput the cost estimate uses."""
    marks: tuple[int, ...]
    sources: tuple[str, ...] = ()
    """A transfer's committed pretrainings: tuning seed 200 + i transfers from the (i mod n)-th (transfer_study's)."""
    transfer: dict[str, Any] = field(default_factory=dict)
    """A transfer's base settings over its source's PPO: ``ppo`` fields and ``method_kwargs``, the arm's
    standard-v1 transfer settings (the preset's ``transfer.<method>``), kept here as data so that the base stays
    what it was when the presets change."""


_MARKS = (250_000, 500_000, 1_000_000)
HAT_TRANSFER = {"ppo": {"group_lr": {"gating": 2e-4}},
                "method_kwargs": {"keep_critic": True, "gating_start": "source-blend"}}
"""HAT's adopted transfer settings over its pretraining's PPO (standard-v1's ``transfer.hat``)."""
MCP_TRANSFER: dict[str, Any] = {"ppo": {}, "method_kwargs": {"keep_critic": True}}
"""MCP's (standard-v1's ``transfer.mcp``)."""
LR_TRANSFER: dict[str, Any] = {"ppo": {"lr": 6e-5}, "method_kwargs": {}}
"""Finetune's and Option-Critic's: every weight at 3x the pretraining's rate (standard-v1's ``transfer.finetune``
and ``transfer.option-critic``)."""
PHASES: dict[str, Phase] = {p.name: p for p in (
    Phase("flat", "hatrl/AntContinuousGoal-v0", "gaussian", 1_000_000, "pretrained/ant/flat", _MARKS),
    Phase("hat-pretrain", "hatrl/AntContinuousGoal-v0", "hat", 2_000_000, "pretrained/ant/hat", (*_MARKS, 2_000_000)),
    Phase("hat-transfer", ts.TARGET, "hat", 1_000_000, "pretrained/ant/hat", _MARKS, sources=ts.SOURCES["hat"],
          transfer=HAT_TRANSFER),
    # the other arms' transfers, to check standard-v2's settings on them before its results are reported
    Phase("mcp-transfer", ts.TARGET, "mcp", 1_000_000, "pretrained/ant/mcp", _MARKS, sources=ts.SOURCES["mcp"],
          transfer=MCP_TRANSFER),
    Phase("finetune-transfer", ts.TARGET, "finetune", 1_000_000, "pretrained/ant/flat", _MARKS,
          sources=ts.SOURCES["finetune"], transfer=LR_TRANSFER),
    Phase("oc-transfer", ts.TARGET, "option-critic", 1_000_000, ts.SOURCES["option-critic"][0], _MARKS,
          sources=ts.SOURCES["option-critic"], transfer=LR_TRANSFER),
)}


@dataclass(frozen=True)
class Candidate:
    name: str
    phase: str
    why: str
    ppo: dict[str, Any] = field(default_factory=dict)
    """PPOConfig fields over the phase's base."""
    lr_scale: float = 1.0
    """Multiplies the base's ``lr`` and every ``group_lr`` (applied after ``ppo``)."""
    train: dict[str, Any] = field(default_factory=dict)
    """TrainConfig fields (``n_envs``)."""
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    """Keys of the phase's policy over the base's (a transfer builds its networks as its source's: none)."""


ALL = tuple(PHASES)
_K4_LOG_STD = round(-2.0 + math.log(4 * 0.5) / 2, 3)
"""The primitives' initial log-std that starts 4 gates of 1/2 at the flat policy's std exp(-2), as the base's -1.307
(-2 + ln(8 * 0.5) / 2) does for 8: the initial noise is a lever of its own (``flat_noise_ant.md``)."""
ALL_LEVERS: dict[str, Any] = {"train": {"n_envs": 8}, "ppo": {"n_steps": 64, "minibatch_size": 128, "n_epochs": 5}}
"""8 envs x 64 steps, minibatch 128, 5 epochs: the candidates that can halve the cost, at several learning rates."""
_VARIANTS: tuple[tuple[tuple[str, ...], str, str, dict[str, Any]], ...] = (
    (ALL, "base", "today's settings", {}),
    (ALL, "e5-lr1.5", "5 epochs (half the update's gradient steps), lr x1.5 for the steps lost",
     {"ppo": {"n_epochs": 5}, "lr_scale": 1.5}),
    (ALL, "e5-lr2", "5 epochs, lr x2", {"ppo": {"n_epochs": 5}, "lr_scale": 2.0}),
    (ALL, "mb64", "minibatch 64: half the gradient steps, each on twice the samples", {"ppo": {"minibatch_size": 64}}),
    (ALL, "mb64-lr1.4", "minibatch 64, lr x1.4 (the square-root rule)",
     {"ppo": {"minibatch_size": 64}, "lr_scale": 1.4}),
    (ALL, "mb64-lr2", "minibatch 64, lr x2 (the linear rule)", {"ppo": {"minibatch_size": 64}, "lr_scale": 2.0}),
    (ALL, "mb128", "minibatch 128: a quarter of the gradient steps", {"ppo": {"minibatch_size": 128}}),
    (ALL, "mb128-lr1.4", "minibatch 128, lr x1.4", {"ppo": {"minibatch_size": 128}, "lr_scale": 1.4}),
    (ALL, "mb128-lr2", "minibatch 128, lr x2 (the square-root rule)",
     {"ppo": {"minibatch_size": 128}, "lr_scale": 2.0}),
    (ALL, "env4-mb64", "4 envs x 128 steps (the rollout's inference batched by 4), minibatch 64",
     {"train": {"n_envs": 4}, "ppo": {"n_steps": 128, "minibatch_size": 64}}),
    (ALL, "env4-mb64-lr2", "4 envs x 128 steps, minibatch 64, lr x2",
     {"train": {"n_envs": 4}, "ppo": {"n_steps": 128, "minibatch_size": 64}, "lr_scale": 2.0}),
    (ALL, "env8-mb64", "8 envs x 64 steps, minibatch 64",
     {"train": {"n_envs": 8}, "ppo": {"n_steps": 64, "minibatch_size": 64}}),
    (ALL, "env8-mb64-lr2", "8 envs x 64 steps, minibatch 64, lr x2",
     {"train": {"n_envs": 8}, "ppo": {"n_steps": 64, "minibatch_size": 64}, "lr_scale": 2.0}),
    (ALL, "anneal-lr2", "lr x2 annealed linearly to 0 (--anneal-lr): faster early, as small late",
     {"ppo": {"anneal_lr": True}, "lr_scale": 2.0}),
    (ALL, "env8-mb128-e5-lr2", "every lever at once (8 x 64 steps, minibatch 128, 5 epochs, lr x2): the one most "
     "likely to reach half the cost", {**ALL_LEVERS, "lr_scale": 2.0}),
    (ALL, "env8-mb128-e5-lr4", "every lever at once, lr x4: at lr x2 the flat policy's approx-KL per update was "
     "0.0031 against the base's 0.0045 (first 200 updates, tuning seed 200), 8x fewer gradient steps moving it less",
     {**ALL_LEVERS, "lr_scale": 4.0}),
    (ALL, "env8-mb128-e5-lr8", "every lever at once, lr x8: the base's lr x gradient steps per update",
     {**ALL_LEVERS, "lr_scale": 8.0}),
    (ALL, "env8-mb128-e5-lr8-anneal", "every lever at once, lr x8 annealed linearly to 0: lr x8 learned the flat "
     "policy's and HAT's pretraining skills sooner than the base, but HAT's transfer less late (tuning seed 200: "
     "14.1 goals at 1M against 21.6, approx-KL per update 0.079 against 0.045 over the last 750 updates)",
     {**ALL_LEVERS, "ppo": {**ALL_LEVERS["ppo"], "anneal_lr": True}, "lr_scale": 8.0}),
    (ALL, "env8-mb64-e5-lr2", "8 x 64 steps, minibatch 64, 5 epochs, lr x2: twice the gradient steps of "
     "minibatch 128 (40 per update against the base's 160) at about the same cost (candidate_cost.md: the rollout "
     "is most of what is left)",
     {"train": {"n_envs": 8}, "ppo": {"n_steps": 64, "minibatch_size": 64, "n_epochs": 5}, "lr_scale": 2.0}),
    (ALL, "env16-mb128-e5-lr2", "16 envs x 32 steps, minibatch 128, 5 epochs, lr x2: the flat policy's rollout "
     "is most of its cost, and 8 envs leave it above half (candidate_cost.md)",
     {"train": {"n_envs": 16}, "ppo": {"n_steps": 32, "minibatch_size": 128, "n_epochs": 5}, "lr_scale": 2.0}),
    (("hat-pretrain",), "k4", "4 primitives instead of 8 (the composite's initial std kept); pretraining only, "
     "a transfer keeps its source's 8",
     {"policy_kwargs": {"n_primitives": 4, "log_std_init": _K4_LOG_STD}}),
)
CANDIDATES: dict[tuple[str, str], Candidate] = {
    (p, name): Candidate(name, p, why, **kw) for phases, name, why, kw in _VARIANTS for p in phases}


def base_settings(phase: Phase) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """The base's PPO, policy kwargs and method kwargs: the committed run's, complete (a transfer's: its source's
    PPO with the phase's :attr:`Phase.transfer`, the source's networks, the adopted transfer kwargs)."""
    cfg = json.loads((ROOT / phase.base_run / "config.json").read_text())["config"]
    if phase.sources:
        return {**cfg["ppo"], **phase.transfer["ppo"]}, {}, dict(phase.transfer["method_kwargs"])
    return dict(cfg["ppo"]), dict(cfg["policy_kwargs"]), dict(cfg["method_kwargs"])


def _scaled(x: float, s: float) -> float:
    return float(f"{x * s:.4g}")


def settings(c: Candidate) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any], dict[str, Any]]:
    """The candidate's PPO, policy kwargs, method kwargs and TrainConfig fields, resolved over the base."""
    ppo, pk, mk = base_settings(PHASES[c.phase])
    ppo = {**ppo, **c.ppo}
    if c.lr_scale != 1.0:
        ppo["lr"] = _scaled(ppo["lr"], c.lr_scale)
        ppo["group_lr"] = {g: _scaled(v, c.lr_scale) for g, v in ppo.get("group_lr", {}).items()}
    base_envs = json.loads((ROOT / PHASES[c.phase].base_run / "config.json").read_text())["config"].get("n_envs", 1)
    return ppo, {**pk, **c.policy_kwargs}, mk, {"n_envs": base_envs, **c.train}  # stated: no preset's count


def describe(c: Candidate) -> str:
    """The candidate's overrides, as the tables show them (the same for every phase; ``--list`` gives the values)."""
    parts = [f"{k} {json.dumps(v)}" for k, v in {**c.train, **c.ppo, **c.policy_kwargs}.items()]
    return ", ".join(parts + ([f"lr x{c.lr_scale:g} (every group)"] if c.lr_scale != 1.0 else [])) or "none"


def source(c: Candidate, seed: int) -> Path | None:
    s = PHASES[c.phase].sources
    return ROOT / s[(seed - TUNING_SEEDS[0]) % len(s)] if s else None


def _flags(values: dict[str, Any]) -> list[str]:
    from hatrl.cli import config_flags

    out: list[str] = []
    for k, v in values.items():
        out += [f"--{k.replace('_', '-')}", json.dumps(v)] if isinstance(v, dict) else config_flags({k: v})
    return out


def train_cmd(c: Candidate, seed: int, out: Path, smoke: bool = False) -> list[str]:
    """The ``hatrl`` command of one run: every PPO field and kwarg stated, so that neither a preset nor a default
    that changes later changes the run."""
    ph = PHASES[c.phase]
    ppo, pk, mk, top = settings(c)
    run = {"steps": ph.steps, "eval_every": ts.EVAL_EVERY, "eval_episodes": ts.EVAL_EPISODES, "env_kwargs": {}}
    if smoke:
        ppo = {**ppo, **SMOKE["ppo"]}
        run = {k: SMOKE[k] for k in run}
    src = source(c, seed)
    head = ["transfer", "--from", str(src)] if src else ["train"]
    cmd = [sys.executable, "-m", "hatrl.cli", *head, "--method", ph.method, "--task", ph.task, "--out", str(out),
           "--quiet", *_flags({"total_steps": run["steps"], "seed": seed, **top, "eval_every": run["eval_every"],
                               "eval_episodes": run["eval_episodes"], "tensorboard": False})]
    cmd += _flags(ppo)
    for k, d in (("policy_kwargs", pk), ("method_kwargs", mk), ("env_kwargs", run["env_kwargs"])):
        if d:
            cmd += _flags({k: d})
    return cmd


def resolved(c: Candidate, seed: int = TUNING_SEEDS[0]) -> Any:
    """The TrainConfig that the candidate's command runs, as ``hatrl`` resolves it (its own parser, presets and
    transfer rules)."""
    from hatrl.cli import _train_config, make_parser
    from hatrl.transfer import transfer_config

    args = make_parser().parse_args(train_cmd(c, seed, ROOT / "runs" / NAME / "never-created")[3:])
    return transfer_config(_train_config(args, source(c, seed)))


STUDY_SETS = {"task", "method", "total_steps", "seed", "ppo", "policy_kwargs", "method_kwargs", "env_kwargs",
              "init_from", "eval_every", "eval_episodes", "tensorboard", "preset"}
"""TrainConfig fields the study sets for every candidate alike (a candidate's ``train`` may not)."""


def check(c: Candidate) -> None:
    """Raise a ValueError that names the problem unless every override of ``c`` is an option of ``hatrl train``
    with a valid value and the candidate keeps the :data:`BATCH`."""
    from hatrl.config import PPOConfig, TrainConfig
    from hatrl.methods import get_method
    from hatrl.policies.composite_config import CompositeConfig
    from hatrl.policies.gaussian import GaussianPolicy

    ph = PHASES[c.phase]
    ppo_ok = {f.name for f in fields(PPOConfig)}
    train_ok = {f.name for f in fields(TrainConfig)} - STUDY_SETS
    if ph.sources:
        policy_ok: set[str] = set()
    elif ph.method == "hat":
        policy_ok = {f.name for f in fields(CompositeConfig)}
    else:
        policy_ok = set(inspect.signature(GaussianPolicy).parameters) - {"observation_space", "action_space"}
    for what, given, ok in (("PPO option", c.ppo, ppo_ok), ("TrainConfig option", c.train, train_ok),
                            ("policy kwarg", c.policy_kwargs, policy_ok)):
        if set(given) - ok:
            raise ValueError(f"candidate {c.phase}/{c.name}: unknown {what}(s) {sorted(set(given) - ok)} "
                             f"(known: {', '.join(sorted(ok)) or 'none: a transfer builds its source networks'})")
    try:
        cfg = resolved(c)
        get_method(cfg.method, transfer=bool(ph.sources)).resolve_kwargs(cfg.method_kwargs, bool(ph.sources))
        if ph.method == "hat":
            CompositeConfig(**cfg.policy_kwargs)
    except (ValueError, TypeError) as e:  # ConfigError is a ValueError
        raise ValueError(f"candidate {c.phase}/{c.name}: {e}") from e
    if cfg.batch_size != BATCH:
        raise ValueError(f"candidate {c.phase}/{c.name}: n_steps x n_envs = {cfg.batch_size}, not {BATCH}: the "
                         "evaluations (every EVAL_EVERY updates) would fall at other env steps than the base's")


# ---------------------------------------------------------------- running


@dataclass(frozen=True)
class Paths:
    runs: Path
    results: Path
    """Where ``cost_study.md/.csv/.png`` and the kept runs (``cost_study/``) go."""

    @property
    def kept(self) -> Path:
        return self.results / NAME


def updates_needed(c: Candidate, smoke: bool = False) -> int:
    if not smoke:
        return PHASES[c.phase].steps // BATCH
    return SMOKE["steps"] // (SMOKE["ppo"]["n_steps"] * c.train.get("n_envs", 1))


def run_one(c: Candidate, seed: int, paths: Paths, smoke: bool = False) -> str:
    out = paths.runs / c.phase / c.name / f"seed{seed}"
    cpu_log = out.parent / f"seed{seed}.cpu.jsonl"
    dest = paths.kept / c.phase / c.name / f"seed{seed}"
    files = {cpu_log: "cpu.jsonl"}
    label = f"{c.phase}/{c.name} seed {seed}"
    if ts._updates_done(out) >= updates_needed(c, smoke):
        ts.keep(out, dest, KEPT_COLUMNS, files)
        return f"{label}: done"
    cmd = train_cmd(c, seed, out, smoke)
    if (out / "config.json").exists():
        cmd.append("--resume")
    out.parent.mkdir(parents=True, exist_ok=True)
    start, t0 = ts._updates_done(out), time.monotonic()
    with (out.parent / f"seed{seed}.log").open("a") as log:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                                env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})
        _, status, usage = os.wait4(proc.pid, 0)  # the CPU time of this process alone, whatever else runs
        proc.returncode = rc = os.waitstatus_to_exitcode(status)
    rec = {"from_update": start, "to_update": ts._updates_done(out), "user_s": usage.ru_utime,
           "sys_s": usage.ru_stime, "wall_s": time.monotonic() - t0, "rc": rc,
           "time": dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%S%z")}
    with cpu_log.open("a") as f:
        f.write(json.dumps(rec) + "\n")
    if rc == 0:
        ts.keep(out, dest, KEPT_COLUMNS, files)
    return f"{label}: {'finished' if rc == 0 else f'failed ({rc}), see {out.parent}/seed{seed}.log'}"


# ---------------------------------------------------------------- summary


def read_kept(kept: Path) -> list[dict[str, Any]]:
    """One row per kept (phase, candidate, seed): its evaluations, progress rows and CPU records."""
    rows = []
    for d in sorted(p for p in kept.glob("*/*/seed*") if p.is_dir()):
        f = d / "cpu.jsonl"
        cpu = [json.loads(x) for x in f.read_text().splitlines() if x.strip()] if f.exists() else []
        rows.append({"phase": d.parent.parent.name, "cand": d.parent.name, "seed": int(d.name[4:]), "cpu": cpu,
                     **ts.read_run(d)})
    return rows


def cpu_ratio(records: list[dict[str, Any]], update: int) -> float | None:
    """CPU / wall time of the process that trained ``update`` (the last record that covers it: a resumed run
    redoes the updates after its last checkpoint); None where none is recorded."""
    for r in reversed(records):
        if r["from_update"] < update <= r["to_update"] and r["wall_s"] > 0:
            return (r["user_s"] + r["sys_s"]) / r["wall_s"]
    return None


def cpu_seconds(run: dict[str, Any]) -> dict[int, float]:
    """Cumulative CPU-seconds of training by update: each update's engine seconds (``rollout_s + update_s``, wall
    clock) times its process's CPU / wall ratio (1 where it is not recorded)."""
    t, out = 0.0, {}
    for p in run["progress"]:
        u = int(float(p["update"]))
        f = cpu_ratio(run["cpu"], u)
        t += (float(p["rollout_s"]) + float(p["update_s"])) * (1.0 if f is None else f)
        out[u] = t
    return out


def curve(run: dict[str, Any]) -> list[tuple[int, float, float]]:
    """(env steps, goals per episode, CPU-seconds to then) at each evaluation."""
    cum = cpu_seconds(run)
    return [(int(e["env_steps"]), ts._goals(e), cum.get(int(e["update"]), math.nan)) for e in run["evals"]]


def run_cost(run: dict[str, Any]) -> dict[str, Any]:
    """The run's env steps, CPU-seconds per 1000 env steps, and the lowest CPU / wall ratio of its processes."""
    cum = cpu_seconds(run)
    steps = int(float(run["progress"][-1]["env_steps"])) if run["progress"] else 0
    ratios = [x for x in (cpu_ratio(run["cpu"], u) for u in cum) if x is not None]
    return {"steps": steps, "cpu_per_1k": 1000 * cum[max(cum)] / steps if steps else math.nan,
            "cpu_wall": min(ratios) if ratios else None}


def at(points: list[tuple[int, float, float]], mark: int) -> float | None:
    """Goals at the evaluation nearest ``mark`` (within half an evaluation interval; a 1M run's last is at
    999,936 env steps)."""
    near = [(abs(s - mark), g) for s, g, _ in points if abs(s - mark) <= EVAL_STEPS // 2]
    return min(near)[1] if near else None


@dataclass(frozen=True)
class Verdict:
    passed: bool | None
    """None: not judged (too few seeds or evaluations)."""
    text: str


def t_quantile(q: float, dof: int) -> float:
    """Student's t quantile by the Cornish-Fisher expansion around the normal's (Abramowitz & Stegun 26.7.5): its
    tail probability within 1% of ``1 - q`` from 6 degrees of freedom on, and a little too large below that (0.78%
    for 0.625% at 2)."""
    z = statistics.NormalDist().inv_cdf(q)
    return (z + (z**3 + z) / (4 * dof) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * dof**2)
            + (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / (384 * dof**3))


def screen(base: list[dict[int, float]], cand: list[dict[int, float]], start: int = JUDGE_FROM,
           alpha: float = ALPHA) -> Verdict:
    """The screening rule (module docstring) on skill curves, one ``{env steps: goals}`` per seed: at every
    evaluation from ``start`` on that every seed of both has, mean(cand) >= mean(base) - tol."""
    if len(base) < 2:
        return Verdict(None, f"n/a: the base has {len(base)} seed(s); its spread needs 2")
    if not cand:
        return Verdict(None, "n/a: no runs")
    points = sorted(p for p in set.intersection(*(set(c) for c in base + cand)) if p >= start)
    if not points:
        return Verdict(None, f"n/a: no common evaluation from {_k(start)} yet")
    mb = {p: statistics.fmean(c[p] for c in base) for p in points}
    mc = {p: statistics.fmean(c[p] for c in cand) for p in points}
    s_b = math.sqrt(statistics.fmean(statistics.variance([c[p] for c in base]) for p in points))
    tol = t_quantile(1 - alpha / len(points), len(points) * (len(base) - 1)) * s_b * math.sqrt(
        1 / len(cand) + 1 / len(base))
    worst = min(points, key=lambda p: mc[p] - mb[p])
    d, bad = mc[worst] - mb[worst], sum(mc[p] < mb[p] - tol for p in points)
    where = f"worst {d:+.1f} at {_k(worst)}, tol {tol:.1f}"
    if not bad:
        return Verdict(True, f"no worse to {_k(points[-1])} ({where})")
    return Verdict(False, f"worse at {bad} of {len(points)} evaluations ({where})")


def _k(steps: int) -> str:
    return f"{steps / 1e6:g}M" if steps >= 1_000_000 else f"{steps // 1000}k" if steps >= 1000 else str(steps)


def _cell(values: list[float | None]) -> str:
    v = [x for x in values if x is not None]
    if not v:
        return ""
    return f"{statistics.fmean(v):.1f}" + (f" ({', '.join(f'{x:.1f}' for x in v)})" if len(v) > 1 else "")


def phase_table(ph: Phase, runs: dict[str, dict[int, dict[str, Any]]]) -> str:
    """The phase's table: one row per candidate with kept runs, in the candidates' order."""
    curves = {n: {s: curve(r) for s, r in by_seed.items()} for n, by_seed in runs.items()}
    costs = {n: {s: run_cost(r) for s, r in by_seed.items()} for n, by_seed in runs.items()}
    per_1k = {n: statistics.median(c["cpu_per_1k"] for c in cs.values()) for n, cs in costs.items()}
    goals = {n: [{s: g for s, g, _ in pts} for pts in cs.values()] for n, cs in curves.items()}
    head = ["candidate", "overrides", "seeds", "CPU-s / 1k env steps", "x base",
            *[f"goals @{_k(m)}" for m in ph.marks], "verdict (screening)", "CPU / wall"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    order = [n for (p, n) in CANDIDATES if p == ph.name]
    for n in sorted(runs, key=lambda n: order.index(n) if n in order else len(order)):
        c = CANDIDATES.get((ph.name, n))
        cs = costs[n]
        seeds = ", ".join(f"{s}" + ("" if v["steps"] >= ph.steps - BATCH else f" (to {_k(v['steps'])})")
                          for s, v in sorted(cs.items()))
        ratio = per_1k[n] / per_1k["base"] if "base" in per_1k and n != "base" else None
        verdict = "the reference" if n == "base" else screen(goals.get("base", []), goals[n]).text
        walls = [v["cpu_wall"] for v in cs.values() if v["cpu_wall"] is not None]
        cells = [n, describe(c) if c else "?", seeds, f"{per_1k[n]:.3f}", f"{ratio:.2f}" if ratio else "",
                 *[_cell([at(curves[n][s], m) for s in sorted(curves[n])]) for m in ph.marks], verdict,
                 f"{min(walls):.2f}" if walls else "not recorded"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def throughput(ph: Phase) -> tuple[float, float]:
    """Env steps per second of the committed run ``ph.base_run`` (the median of its updates) and the rollout's
    median share of an update's time (an evaluation step costs about a rollout step)."""
    with (ROOT / ph.base_run / "progress.csv").open() as f:
        rows = list(csv.DictReader(f))
    sps = statistics.median(float(r["sps"]) for r in rows)
    share = statistics.median(float(r["rollout_s"]) / (float(r["rollout_s"]) + float(r["update_s"])) for r in rows)
    return sps, share


def estimate() -> str:
    """Each phase's CPU-hours at its base's throughput (an upper bound for the cheaper candidates): one run (its
    evaluations' 1000-step episodes at a rollout step's cost), the base on the 3 tuning seeds, the whole table
    screened (every other candidate on seed 200) and a finalist's 3 seeds."""
    lines = ["| phase | budget | env steps / s (base, committed run) | one run | base, 3 seeds | the table screened "
             "(runs) | a finalist, 3 seeds |", "|---|---:|---:|---:|---:|---:|---:|"]
    for ph in PHASES.values():
        sps, share = throughput(ph)
        evals = (ph.steps // EVAL_STEPS + 1) * ts.EVAL_EPISODES * 1000
        one = (ph.steps + evals * share) / sps / 3600
        n = sum(p == ph.name for p, _ in CANDIDATES) - 1 + len(TUNING_SEEDS)
        lines.append(f"| {ph.name} | {_k(ph.steps)} | {sps:.0f} (`{ph.base_run}`) | {one:.2f} | "
                     f"{3 * one:.1f} | {n * one:.1f} ({n}) | {3 * one:.1f} |")
    return "\n".join(lines)


def candidates_table() -> str:
    lines = ["| candidate | phases | overrides | why |", "|---|---|---|---|"]
    seen: dict[str, list[str]] = {}
    for p, n in CANDIDATES:
        seen.setdefault(n, []).append(p)
    for n, phases in seen.items():
        c = CANDIDATES[(phases[0], n)]
        lines.append(f"| {n} | {', '.join(phases)} | {describe(c)} | {c.why} |")
    return "\n".join(lines)


LAUNCH = ("nohup nice -n 19 .venv/bin/python benchmarks/cost_study.py --phase flat --only "
          "base,env8-mb128-e5-lr2,env8-mb128-e5-lr4,env8-mb128-e5-lr8,env8-mb64-e5-lr2,e5-lr1.5,env8-mb64 --jobs 1 "
          "> runs/cost_study.log 2>&1 &")


def summarize(paths: Paths) -> str:
    rows = read_kept(paths.kept)
    paths.results.mkdir(parents=True, exist_ok=True)
    with (paths.results / f"{NAME}.csv").open("w", newline="") if rows else open(os.devnull, "w") as f:
        w = csv.writer(f)
        w.writerow(["phase", "candidate", "seed", "env_steps", "cpu_s", "goals_reached", "return_mean"])
        for r in rows:
            for (steps, g, cpu), e in zip(curve(r), r["evals"], strict=True):
                w.writerow([r["phase"], r["cand"], r["seed"], steps, f"{cpu:.6g}", f"{g:.3g}",
                            f"{e['return_mean']:.6g}"])
    runs: dict[str, dict[str, dict[int, dict[str, Any]]]] = {}
    for r in rows:
        runs.setdefault(r["phase"], {}).setdefault(r["cand"], {})[r["seed"]] = r
    parts = []
    for ph in PHASES.values():
        if ph.name in runs:
            ppo = settings(CANDIDATES[(ph.name, "base")])[0]
            base = ", ".join(f"{k} {json.dumps(ppo[k])}" for k in ("n_steps", "minibatch_size", "n_epochs", "lr",
                                                                   "group_lr") if ppo.get(k))
            what = (f"the PPO of its source (`{'`, `'.join(ph.sources)}` for even and odd seeds) with HAT's "
                    "adopted transfer settings" if ph.sources else f"`{ph.base_run}`'s config")
            parts.append(f"## {ph.name}: {ph.method} on `{ph.task}`, {_k(ph.steps)} env steps\n\nBase: {what} "
                         f"({base}).\n\n" + phase_table(ph, runs[ph.name]))
    if rows:
        _plot(runs, paths.results / f"{NAME}.png")
        parts.append(f"![skill curves against env steps and CPU-seconds]({NAME}.png)")
    else:
        parts.append(f"**No runs yet.** Start the screening of the flat policy (its candidates on seed 200, the "
                     f"base on 200-202) with\n\n    {LAUNCH}\n\nand the finalists of the next phases with "
                     f"`--phase hat-pretrain --only base,NAME,... --seeds 200,201,202` (and `--phase "
                     f"hat-transfer`); `--list` shows every run's command.")
    text = (f"# Cost study: PPO settings that learn as much per CPU-second\n\n"
            f"Written by `benchmarks/cost_study.py` ({dt.date.today()}, {ts._cpu()}). Issue 39 item 2: settings "
            f"that cost less per env step at the same learning per env step. Goals reached per 1000-step episode "
            f"of the deterministic policy, {ts.EVAL_EPISODES} fresh episodes every {ts.EVAL_EVERY} updates of "
            f"{BATCH} env steps, on tuning seeds {TUNING_SEEDS[0]}-{TUNING_SEEDS[-1]}; goals cells: the mean over "
            f"seeds (each seed's). CPU-seconds: the engine's seconds per update (`rollout_s + update_s`, "
            f"progress.csv: wall clock) times the training process's CPU / wall ratio (`os.wait4`; \"CPU / wall\": "
            f"the lowest of a candidate's processes, below ~0.9 the process waited for a core), evaluations and "
            f"start-up left out; the median over seeds, and its ratio to the phase's base. The verdict is a "
            f"screening rule, not the claim test: from {JUDGE_FROM // 1000}k on, at every evaluation, the "
            f"candidate's mean >= the base's mean - t s_b sqrt(1/n_c + 1/n_b) (s_b the base seeds' spread pooled "
            f"over the m evaluations, t Student's quantile at 1 - {ALPHA}/m: Bonferroni's, so that an equal "
            f"candidate passes about {1 - ALPHA:.0%} of the time; \"tol\" in the verdict).\n\n"
            + "\n\n".join(parts) + "\n\n## The candidates\n\n" + candidates_table()
            + "\n\n## Cost estimate (CPU-hours, one core)\n\nAt each phase's base throughput (the median update of "
              "its committed run; the cheaper candidates cost less), the evaluations' episodes at a rollout step's "
              "cost; two jobs on the two cores halve the wall time.\n\n" + estimate() + "\n\n"
            + ts.kept_findings(paths.results / f"{NAME}.md"))
    (paths.results / f"{NAME}.md").write_text(text)
    return text


def _plot(runs: dict[str, dict[str, dict[int, dict[str, Any]]]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    phases = [p for p in PHASES if p in runs]
    fig, axes = plt.subplots(len(phases), 2, figsize=(11, 3.6 * len(phases)), squeeze=False)
    cmap = plt.get_cmap("tab20")
    for row, p in zip(axes, phases, strict=True):
        order = [n for (q, n) in CANDIDATES if q == p]
        for i, n in enumerate(sorted(runs[p], key=lambda n: order.index(n) if n in order else len(order))):
            curves = [curve(r) for r in runs[p][n].values()]
            common = sorted(set.intersection(*({s for s, _, _ in c} for c in curves)))
            if not common:
                continue
            g = [statistics.fmean(next(x for s, x, _ in c if s == k) for c in curves) for k in common]
            h = [statistics.fmean(next(t for s, _, t in c if s == k) for c in curves) / 3600 for k in common]
            style = {"color": "black", "lw": 2.2} if n == "base" else {"color": cmap(i % 20), "lw": 1.1}
            label = f"{n} ({len(curves)} seed{'s' if len(curves) > 1 else ''})"
            row[0].plot([0] + [k / 1e3 for k in common], [0.0, *g], marker=".", label=label, **style)
            row[1].plot([0.0, *h], [0.0, *g], marker=".", label=label, **style)
        row[0].set_title(f"{p}: goals against env steps")
        row[1].set_title(f"{p}: goals against CPU-hours")
        row[0].set_xlabel("env steps (k)")
        row[1].set_xlabel("CPU-hours (engine seconds x CPU / wall)")
        row[0].set_ylabel("goals per episode (deterministic)")
        row[0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


# ---------------------------------------------------------------- command line


def smoke(jobs: int) -> int:
    """Every phase's base, a tiny budget (:data:`SMOKE`), into a temporary directory, then its summary: the
    machinery end to end (commands, CPU records, keeping, summary, plot) without the real cost."""
    tmp = Path(tempfile.mkdtemp(prefix="cost_study_smoke_"))
    paths = Paths(tmp / "runs", tmp / "results")
    work = [CANDIDATES[(p, "base")] for p in PHASES]
    with ThreadPoolExecutor(jobs) as pool:
        results = [f.result() for f in [pool.submit(run_one, c, TUNING_SEEDS[0], paths, True) for c in work]]
    print("\n".join(results))
    print(summarize(paths))
    print(f"smoke run in {tmp} (runs, kept results, {NAME}.md/.csv/.png)")
    return 0 if all(r.endswith("finished") for r in results) else 1


def _seeds(text: str) -> list[int]:
    seeds = [int(s) for s in text.split(",") if s.strip()]
    if not seeds or not set(seeds) <= set(TUNING_SEEDS):
        sys.exit(f"cost_study: seeds must be among the tuning seeds {TUNING_SEEDS}, got {text!r}")
    return seeds


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--phase", choices=list(PHASES), help="the phase to run (--list: default every phase)")
    ap.add_argument("--only", help="comma-separated candidates of --phase (default: all of them, in order)")
    ap.add_argument("--seeds", default=str(TUNING_SEEDS[0]), help="seeds of the candidates other than base")
    ap.add_argument("--base-seeds", default=",".join(map(str, TUNING_SEEDS)), help="seeds of the phase's base")
    ap.add_argument("--jobs", type=int, default=1, help="runs at a time")
    ap.add_argument("--runs", type=Path, default=ROOT / "runs" / NAME)
    ap.add_argument("--summarize-only", action="store_true")
    ap.add_argument("--list", action="store_true", help="the runs, their commands and what is done; the cost")
    ap.add_argument("--smoke", action="store_true", help="every phase's base at a tiny budget, into a temp dir")
    a = ap.parse_args(argv)
    try:
        for c in CANDIDATES.values():
            check(c)
    except ValueError as e:
        sys.exit(f"cost_study: {e}")
    if a.jobs < 1:
        sys.exit("cost_study: --jobs must be >= 1")
    if a.smoke:
        sys.exit(smoke(a.jobs))
    phases = [a.phase] if a.phase else list(PHASES)
    names = [n.strip() for n in a.only.split(",") if n.strip()] if a.only else None
    if names is not None and a.phase is None:
        sys.exit("cost_study: --only names candidates of one --phase")
    bad = [n for n in names or () if (a.phase, n) not in CANDIDATES]
    if bad:
        sys.exit(f"cost_study: unknown candidates {bad} of phase {a.phase} (see --list)")
    seeds, base_seeds = _seeds(a.seeds), _seeds(a.base_seeds)
    work = [(c, s) for (p, n), c in CANDIDATES.items() if p in phases and (names is None or n in names)
            for s in (base_seeds if n == "base" else seeds)]
    # seed by seed (the screen's pairs of base and candidate first), in --only's order where it is given
    work.sort(key=lambda w: (TUNING_SEEDS.index(w[1]), names.index(w[0].name) if names else 0))
    paths = Paths(a.runs, HERE / "results")
    if a.list:
        for c, s in work:
            d = a.runs / c.phase / c.name / f"seed{s}"
            done = ts._updates_done(d)
            print(f"{c.phase}/{c.name} seed {s}: {done}/{updates_needed(c)} updates; {shlex.join(train_cmd(c, s, d))}")
        print("\nEstimated CPU-hours (one core):\n" + estimate())
        return
    if not a.summarize_only:
        if a.phase is None:
            sys.exit("cost_study: give the --phase to run (flat first; the others' finalists with --only)")
        with ThreadPoolExecutor(a.jobs) as pool:
            for fut in as_completed([pool.submit(run_one, c, s, paths) for c, s in work]):
                print(fut.result(), flush=True)
                summarize(paths)
    print(summarize(paths))


if __name__ == "__main__":
    main()
