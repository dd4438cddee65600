"""The paper's six experiments as data: scales, methods, arms.

An **arm** is one curve (or one point of a curve) of a figure: a method pretrained on a source task and
transferred to a target task (or trained from scratch on the target, or only pretrained), for every seed. An
**experiment** is a named list of arms built from a :class:`Scale`; :mod:`hatrl.experiments.jobs` turns arms into
the job graph, in which equal pretraining runs are one job.

How the paper's method names map onto hatrl methods (``hatrl methods``):

=============  ==========================  ===================================================
paper          pretraining (source task)   transfer (target task)
=============  ==========================  ===================================================
HAT            ``hat`` (alpha, beta > 0)   ``hat`` (alternation, ``period`` P)
MCP            ``mcp`` (alpha = beta = 0)  ``mcp`` (primitives frozen)
Finetune       ``gaussian``                ``finetune`` (every parameter trains)
Scratch        —                           ``gaussian`` on the target task
Option-Critic  ``option-critic``           ``option-critic``
MLSH           ``mlsh``                    ``mlsh`` (sub-policies frozen)
=============  ==========================  ===================================================

Budgets (see :data:`SCALES`), and why. What each scale costs (``hatrl experiment NAME --dry-run`` estimates from
:data:`THROUGHPUT` and, on the engine's fast paths, :data:`FAST_PATH_SPEEDUP`) is in
``benchmarks/results/experiment_costs.md``.

* ``paper``: 10 seeds and 1M transfer env steps, as the paper. **Pretraining 5M env steps** per run: the
  supplementary that would hold the paper's pretraining budget is not public. Flat PPO at these settings is still
  improving on the ant at 1M steps and flattens within a few million; the 8-primitive composite learns more
  slowly (more parameters, one gate per primitive), and primitives that have not converged would confound every
  transfer comparison (primitive quality is itself an experiment, with stages 0.5M, 1M, 2M, 5M from barely
  walking to converged). 5x the transfer budget is the margin; it is also most of the cost (pretraining is most
  of the env steps): a cluster's job (``--backend ray``).
* ``standard``: the scale at which the skills are learned (issue 17). **The calibrated settings**
  (:data:`CALIBRATED_PPO`, :data:`CALIBRATED_POLICIES`, :data:`CALIBRATED_METHODS`: the flat policy walks to 9.7
  goals per episode on the ant at 1M steps under them, and HAT with DR and UR on reaches its skill by 1.5M;
  ``benchmarks/results/calibration.md``), **2M pretraining** (the composite's 1.5M plus a margin, the flat policy's
  curve still rising there), **1M transfer** as the paper, **5 seeds**. The period sweep on the ant pair only (P = 1,
  5, 20); primitive quality at 0.5M, 1M, 2M. The quick and paper scales keep hatrl's default PPO and networks,
  under which their results were made (``results/quick``).
* ``quick``: what a 2-core machine does. **3 seeds** (the fewest for which a bootstrap CI means anything),
  **300k pretraining, 200k transfer** env steps (97 PPO updates; HAT's P = 5 alternation gets ~10 cycles): the
  comparison on the ant pair fits in about an hour on 2 workers, every experiment together (shared pretrainings
  run once) in a night. The period sweep runs on the ant pair only at this scale (P = 1, 5, 20).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from hatrl.envs import ANT_GOAL_ARCS
from hatrl.errors import ConfigError
from hatrl.presets import policy_family, preset


@dataclass(frozen=True)
class Scale:
    """How big an experiment is run. Every budget is in environment steps (summed over envs)."""

    name: str
    seeds: int
    """Seeds 0 .. seeds-1; a transfer of seed s starts from the pretraining of seed s."""
    pretrain_steps: int
    """Every pretraining run on a source task."""
    transfer_steps: int
    """Every transfer and Scratch run on a target task (the x-axis of the learning curves)."""
    comparison_pairs: tuple[tuple[str, str], ...]
    """(source, target) task pairs of the comparison (and the period experiment)."""
    periods: tuple[int, ...]
    """HAT alternation periods P (PPO updates per phase) of the period experiment."""
    period_pairs: tuple[tuple[str, str], ...]
    """(source, target) pairs of the period experiment."""
    quality_stages: tuple[int, ...]
    """Pretraining budgets along one pretraining run (primitive-quality experiment)."""
    trajectory_stages: tuple[int, ...]
    """Transfer budgets along one transfer run at which trajectories are recorded (trajectories experiment)."""
    trajectory_episodes: int = 3
    """Episodes rolled out toward the fixed goal per recorded policy."""
    eval_episodes: int = 5
    """Deterministic evaluation episodes of every final policy of the comparison, transfer-range, period and
    primitive-quality experiments, and of every pretrained policy they start from on its source task (``hatrl
    evaluate``'s measures: what the returns are made of, e.g. goals reached or distance)."""
    random_weight_samples: int = 8
    """Gating-weight vectors w ~ U(0, 1)^k sampled per pretrained policy (ablation, ant)."""
    random_weight_steps: int = 200
    """Environment steps per random-weight rollout (10 s of simulated time at dt 0.05)."""
    n_steps: int = 2048
    """PPO rollout length (one update = n_steps env steps with one env)."""
    ppo: dict[str, Any] = field(default_factory=dict)
    """Other PPOConfig fields for every run (empty: hatrl's defaults, the SB3/CleanRL MuJoCo settings)."""
    policy_kwargs: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Policy kwargs of every run by policy family (:func:`policy_family`: ``"flat"`` for the methods whose actions
    come from one Gaussian network, ``"composite"`` for HAT's and MCP's): the scale's calibration of the
    networks. Where it sets a key it wins over the method spec's :attr:`MethodSpec.policy_kwargs` (whose one key
    today, the flat methods' initial noise, is itself a calibration). Non-empty ones are part of the job ids."""
    task_ppo: dict[str, dict[str, Any]] = field(default_factory=dict)
    """PPOConfig fields by task (its short name, e.g. ``"WalkerTerrain"``) on top of :attr:`ppo` for every run on
    that task (a pretraining on its source, a transfer or Scratch on its target): a task pair whose skill needs
    other PPO settings than the rest (``n_steps`` stays the scale's). Part of the job ids only through the
    configs, which the sweep compares."""
    task_env_kwargs: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Task keywords (``gymnasium.make``) by task short name for every run on that task, e.g. the walker's
    ``slope_ramp``: a calibration of the task that the scale states and every run's config records, so that the
    task's own defaults, and every run made with them, keep their meaning."""
    task_policy_kwargs: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)
    """Policy kwargs by task and policy family on top of :attr:`policy_kwargs` for the runs that build their
    networks on that task: a pretraining on its source, Scratch on its target (a transfer builds its networks as
    its source did). Part of the job ids, as :attr:`policy_kwargs` is."""
    method_kwargs: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Pretraining method kwargs of every run by hatrl method (e.g. ``{"hat": {"kl_max": 10.0}}``), under the
    method spec's own :attr:`MethodSpec.pretrain_kwargs` (an ablation's ``alpha = 0`` still wins)."""
    transfer_kwargs: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Transfer method kwargs by hatrl transfer method (e.g. ``{"hat": {"keep_critic": True}}``) for every
    transfer at this scale (not Scratch), under the method spec's own :attr:`MethodSpec.transfer_kwargs` (a
    period arm's P, hat-keep's kept gating win). Part of the job ids (the non-default ones)."""
    transfer_ppo: dict[str, dict[str, Any]] = field(default_factory=dict)
    """PPOConfig fields by hatrl transfer method over :attr:`ppo` and :attr:`task_ppo` for every transfer at this
    scale (not Scratch, not the pretraining): each arm's transfer settings, tuned on tuning seeds
    (``benchmarks/results/transfer_study.md``; the standard scale reads them from the preset's ``transfer``
    tables). Part of the job ids (:func:`~hatrl.experiments.jobs.ppo_tag`), so runs of other settings stay
    apart."""
    checkpoint_every: int = 10
    """Updates between checkpoints: what an interrupted job loses at most."""
    pretrained: dict[str, str] = field(default_factory=dict)
    """Finished pretrainings to start from instead of training them, by ``"<source task>/<hatrl method>"`` (e.g.
    ``"AntContinuousGoal/hat"``: the pretraining every transfer starts from, so one run only with
    :attr:`pretrain_seed` set, as the demo has it) or ``"<source task>/<hatrl method>/seed<N>"`` (of seed N only;
    what ``hatrl experiment --pretrained DIR`` sets from the run's config, which wins over the seedless key). A
    key that stands for no pretraining of the plan, and a run that differs from its job, are refused before a
    sweep starts (:func:`hatrl.experiments.suite.check_pretrained_runs`). The value: a run directory (usually
    packed, ``hatrl pack``) whose config must equal the pretraining job's at this scale. Its job copies it into
    the results directory (kind ``import``), and everything
    downstream (transfers, the source-task evaluation, the report) reads the copy as it would a trained one (on a
    Ray cluster the path must be one every node sees). What :mod:`hatrl.demo` uses to start from the committed
    pretrainings (``pretrained/``)."""
    purpose: str = ""
    """What the scale is for, when it is not for the paper's questions: the report says it above every result
    (the tiny scale checks the pipeline; its numbers answer nothing)."""
    pretrain_seed: int | None = None
    """Every transfer starts from the pretraining of this seed (None: of its own seed). With one committed
    pretraining per method, the seeds of a transfer then differ in the transfer alone."""

    def __post_init__(self) -> None:
        if self.seeds < 1:
            raise ConfigError(f"--seeds must be >= 1, got {self.seeds}")
        if self.pretrain_seed is not None and self.pretrain_seed < 0:
            raise ConfigError(f"pretrain_seed must be None or >= 0, got {self.pretrain_seed}")
        bad = [k for k in self.pretrained
               if not re.fullmatch(r"[^/]+/[^/]+(/seed[0-9]+)?", k)]
        if bad:
            raise ConfigError(f"pretrained keys are '<source task>/<hatrl method>' or '<source task>/<hatrl "
                              f"method>/seed<N>', e.g. 'AntContinuousGoal/hat/seed0'; got {bad}")


THROUGHPUT: dict[str, float] = {
    "gaussian": 2380.0, "finetune": 2380.0, "hat": 940.0, "mcp": 980.0, "option-critic": 680.0, "mlsh": 740.0,
    "rollout": 1500.0,
}
"""Env steps per CPU second of one job (one worker, one torch thread) on the ant, by hatrl method (CPU time, so
a shared machine's load does not enter), on the default path (``--kernels numpy-flat``, one env; other paths
multiply them by :data:`FAST_PATH_SPEEDUP`, :func:`throughput`); where each figure was measured:
``benchmarks/results/experiment_costs.md``. Used for the job order (longest chains first), ``--dry-run``'s cost
estimate and the ETA of methods not measured yet; the live view's ETA otherwise uses the rates measured during
the sweep."""

FAST_PATH_SPEEDUP: dict[tuple[str, bool], dict[str, float]] = {
    ("numpy", False): {"hat": 1.25, "mcp": 1.17},
    ("numpy-flat", True): {"gaussian": 1.47, "finetune": 1.47, "hat": 1.38, "mcp": 1.34},
    ("numpy", True): {"gaussian": 1.47, "finetune": 1.47, "hat": 1.87, "mcp": 1.82},
}
"""The engine's fast paths' env steps per CPU-second against :data:`THROUGHPUT`'s, by ``(--kernels, at least 8
envs)`` and method (others: 1), measured side by side at the default sizes and PPO settings on one BLAS
thread (``benchmarks/results/hat_cost.md``, 2026-12-18: HAT pretraining and transfer, the flat policy; MCP's
taken as HAT's transfer, which like it trains without DR and UR gradients). The closed-form composite gradient
(``numpy``) changes float32 rounding only; 8 envs of ``n_steps / 8`` change the rollout's segments, and at the
calibrated settings they learn worse (``hat_cost.md``, the learning check), so no scale uses them."""


_FLAT_CALIBRATED = {"gaussian": 0.72, "finetune": 0.72, "option-critic": 0.46, "mlsh": 0.58}
CALIBRATED_SPEEDUP: dict[tuple[str, bool], dict[str, float]] = {
    ("numpy-flat", False): {**_FLAT_CALIBRATED, "hat": 0.75, "mcp": 0.69},
    ("numpy", False): {**_FLAT_CALIBRATED, "hat": 1.03, "mcp": 0.96},
    ("numpy-flat", True): {**_FLAT_CALIBRATED, "gaussian": 0.92, "finetune": 0.92, "hat": 0.92, "mcp": 0.83},
    ("numpy", True): {**_FLAT_CALIBRATED, "gaussian": 0.92, "finetune": 0.92, "hat": 1.39, "mcp": 1.33},
}
"""Env steps per CPU-second at the calibrated settings (:data:`CALIBRATED_PPO`'s minibatch of 32 and
:data:`CALIBRATED_POLICIES`' 256x256 ReLU networks, the ``standard`` scale's), against :data:`THROUGHPUT`'s
(the default settings on the default path), by ``(--kernels, at least 8 envs)`` and method. Measured side by
side with the defaults in one run on one BLAS thread (``benchmarks/results/hat_cost.md``, 2026-12-18: the flat
policy 968 against 700 us per env step on the default path, HAT 2057 against 1549 there and 1508 on the
closed-form gradient, ...; MCP's taken as HAT's transfer, which also trains without DR and UR). The calibrated
flat policy is ~1.4x slower per step (four times the first layers' width, twice the minibatches per epoch); the
composite loses less, and its closed-form gradient gains more at the smaller minibatch (autograd's per-op cost
weighs more). Option-Critic and MLSH (no closed-form kernels; 4 options or sub-policies of the flat policy's size,
plus their terminations, policy over options or master) from the standard sweep itself (2026-12-19, AMD EPYC, the
CPU time of its worker processes over 5 minutes): 184 and 250 env steps per CPU-second, against the flat policy's
1004 in the same sweep on the same machine the day before (its pretraining's median), i.e. 0.18x and 0.25x the
flat policy's rate, which these factors keep relative to the flat policy's (0.72 x 2380 x 184/1004 / 680 = 0.46,
0.72 x 2380 x 250/1004 / 740 = 0.58). That
machine runs every method at ~0.6x :data:`THROUGHPUT`'s base (measured on the Intel machine), so there a
``--dry-run`` under-estimates the CPU-hours by that much (``benchmarks/results/experiment_costs.md``)."""


def throughput(method: str, kernels: str = "numpy-flat", n_envs: int = 1, calibrated: bool = False) -> float:
    """Env steps per CPU-second of one job of ``method`` run with ``--kernels kernels --n-envs n_envs``, at the
    calibrated settings (:data:`CALIBRATED_SPEEDUP`) when ``calibrated``, else at the defaults
    (:data:`THROUGHPUT`, :data:`FAST_PATH_SPEEDUP`)."""
    base = THROUGHPUT.get(method, min(THROUGHPUT.values()))
    table = CALIBRATED_SPEEDUP if calibrated else FAST_PATH_SPEEDUP
    return base * table.get((kernels, n_envs >= 8), {}).get(method, 1.0)


def is_calibrated(config: dict[str, Any]) -> bool:
    """Whether a run's config (``TrainConfig.to_dict()``) trains at the calibrated settings' cost: the
    calibrated minibatch and its method's calibrated networks (:data:`CALIBRATED_POLICIES`). What decides the cost
    is the network widths and the minibatch; the learning rate, gamma and the like cost nothing. Not modelled: the
    epochs per update. The walker pair's runs (:data:`WALKER_PPO`: 20 epochs at minibatch 32, 64x64 networks) are
    costed at the default settings' rates, which they happen to match (measured on the AMD EPYC, 2-3 jobs on 2
    cores: the flat walker ~1600 env steps per second, HAT ~710, against ~1430 and ~700 that the model gives
    there): four times the default's gradient steps per env step on small networks, on a cheaper simulator than
    the ant's."""
    ppo, kwargs = config.get("ppo", {}), config.get("policy_kwargs", {})
    calibrated = CALIBRATED_POLICIES[policy_family(config["method"])]
    return (ppo.get("minibatch_size") == CALIBRATED_PPO["minibatch_size"]
            and all(kwargs.get(k) == v for k, v in calibrated.items() if "hidden" in k))


ANT_PAIR = ("AntContinuousGoal", "TransAntContinuousGoal")
WALKER_PAIR = ("WalkerTerrain", "WalkerHalfSlope")
CHEETAH_PAIR = ("HalfCheetahWall", "HalfCheetahTerrace")
ARC_SOURCE = "AntArcPretrain"
ARCS = ("AntArc1", "AntArc2", "AntArc3", "AntArc4")
TRAJECTORY_ARC = "AntArc3"
TRAJECTORY_THETA = 0.5 * sum(ANT_GOAL_ARCS[TRAJECTORY_ARC])
"""The fixed goal direction of the trajectories experiment: the middle of arc 3 (2π/3, behind-left)."""

_STANDARD = preset("standard")
"""The ``standard`` preset (``src/hatrl/presets.toml``): the one place its values are written; the scale reads
them here, and ``hatrl train`` on a hatrl task gets the same (why each value:
``docs/decisions/calibrated-settings.md``)."""
CALIBRATED_PPO: dict[str, Any] = {k: v for k, v in _STANDARD["ppo"].items() if k != "n_steps"}
"""The calibrated PPO (with ``n_steps`` 512, :attr:`Scale.n_steps`), the same for every method: rl-baselines3-zoo's
PPO for Ant, under which flat PPO learns the ant's and the cheetah's skills within 1M steps where hatrl's default
PPO collapses its noise and learns neither."""

CALIBRATED_POLICIES: dict[str, dict[str, Any]] = _STANDARD["policy"]
"""The calibrated networks by :func:`policy_family`: the zoo's 256x256 ReLU Gaussian at initial std exp(-2) for
every flat method; the composite with one log-std parameter per primitive and action dimension, the flat policy's
critic, gates rescaled to a fixed sum whose output layer starts at gain 1, and primitives at log-std
-2 + ln(4)/2, so that 8 gates of 1/2 start the composite at the flat policy's std exp(-2)."""

MLSH_ROLLOUT_STEPS = 2048
"""The rollout MLSH's schedule is counted in (openai/mlsh's Ant runs: ``--num_rollouts 2000`` env steps per
update; hatrl's default ``n_steps`` 2048): :func:`mlsh_schedule` keeps a master's lifetime in env steps."""


def mlsh_schedule(n_steps: int, warmup: int = 20, joint: int = 30) -> dict[str, int]:
    """MLSH's ``warmup_updates``/``joint_updates`` for PPO updates of ``n_steps`` env steps, so that a master
    lives as many env steps as in MLSH (20 + 30 updates of ~2000 steps, ~100k steps per task sample) whatever the
    update size: 80 + 120 at the calibrated 512. Counted in updates at 512 steps, the defaults gave the master a
    quarter of MLSH's experience before each reset (25.6k steps) and the sub-policies four times as many resets."""
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    f = MLSH_ROLLOUT_STEPS / n_steps
    return {"warmup_updates": max(0, round(warmup * f)), "joint_updates": max(1, round(joint * f))}


CALIBRATED_METHODS: dict[str, dict[str, Any]] = _STANDARD["method"]
"""HAT's pretraining with DR bounded at 10 nats per pair and action dimension (the library default, named so that
the scale states its whole calibration) and MLSH's schedule at the calibrated 512-step updates
(:func:`mlsh_schedule`'s 80 warmup + 120 joint updates, MLSH's ~100k env steps per master)."""

_WALKER = _STANDARD["tasks"]["WalkerTerrain"]
WALKER_PPO: dict[str, Any] = _WALKER["ppo"]
"""The walker pair's PPO (on :data:`CALIBRATED_PPO`'s 512 steps and minibatch 32): rl-baselines3-zoo's Walker2d
settings, under which the ant's settings fall on WalkerTerrain's first slope."""
WALKER_POLICIES: dict[str, dict[str, Any]] = _WALKER["policy"]
"""The walker pair's networks: SB3's default 64x64 tanh actor and critic at initial std 1, the composite at the
same sizes with its 8 primitives at log-std ln(4)/2 under gates of 1/2."""
WALKER_TASK_KWARGS: dict[str, Any] = _WALKER["env"]
"""The walker pair's terrain: slopes ramped in over the first 10 m past the flat start (``slope_ramp``)."""

_TASKS = _STANDARD.get("tasks", {})

TRANSFER_PPO: dict[str, dict[str, Any]] = {m: t["ppo"] for m, t in _STANDARD.get("transfer", {}).items()
                                           if t.get("ppo")}
"""The standard scale's transfer PPO by hatrl transfer method (the preset's ``transfer.<method>.ppo``), over the
pretraining's PPO; chosen on tuning seeds by ``benchmarks/transfer_study.py``; why each value:
``docs/decisions/transfer-settings.md``."""
TRANSFER_KWARGS: dict[str, dict[str, Any]] = {m: t["method"] for m, t in _STANDARD.get("transfer", {}).items()
                                              if t.get("method")}
"""The standard scale's transfer method kwargs by hatrl method (the preset's ``transfer.<method>.method``)."""

SCALES: dict[str, Scale] = {
    "tiny": Scale(
        name="tiny", seeds=2, pretrain_steps=2048, transfer_steps=1024,
        comparison_pairs=(ANT_PAIR, WALKER_PAIR, CHEETAH_PAIR),
        periods=(1, 2), period_pairs=(ANT_PAIR,),
        quality_stages=(512, 1024, 2048),
        trajectory_stages=(256, 512, 1024),
        trajectory_episodes=1, eval_episodes=1, random_weight_samples=2, random_weight_steps=50,
        n_steps=256, ppo={"minibatch_size": 64, "n_epochs": 2}, checkpoint_every=2,
        purpose="a check of the pipeline end to end in minutes (every job, figure and table), not of the paper: "
                "no policy learns a skill in these budgets",
    ),
    "quick": Scale(
        name="quick", seeds=3, pretrain_steps=300_000, transfer_steps=200_000, ppo={"kernels": "numpy-flat"},
        comparison_pairs=(ANT_PAIR, WALKER_PAIR, CHEETAH_PAIR),
        periods=(1, 5, 20), period_pairs=(ANT_PAIR,),
        quality_stages=(50_000, 100_000, 300_000),
        trajectory_stages=(40_000, 100_000, 200_000),
        trajectory_episodes=2, eval_episodes=5,
    ),
    "standard": Scale(
        name="standard", seeds=5, pretrain_steps=2_000_000, transfer_steps=1_000_000,
        comparison_pairs=(ANT_PAIR, WALKER_PAIR, CHEETAH_PAIR),
        periods=(1, 5, 20), period_pairs=(ANT_PAIR,),
        quality_stages=(500_000, 1_000_000, 2_000_000),
        trajectory_stages=(100_000, 300_000, 1_000_000),
        trajectory_episodes=3, eval_episodes=10,
        n_steps=512, ppo=CALIBRATED_PPO, policy_kwargs=CALIBRATED_POLICIES, method_kwargs=CALIBRATED_METHODS,
        task_ppo={t: e["ppo"] for t, e in _TASKS.items() if "ppo" in e},
        task_policy_kwargs={t: e["policy"] for t, e in _TASKS.items() if "policy" in e},
        task_env_kwargs={t: e["env"] for t, e in _TASKS.items() if "env" in e},
        transfer_kwargs=TRANSFER_KWARGS, transfer_ppo=TRANSFER_PPO,
    ),
    "paper": Scale(
        name="paper", seeds=10, pretrain_steps=5_000_000, transfer_steps=1_000_000,
        comparison_pairs=(ANT_PAIR, WALKER_PAIR, CHEETAH_PAIR),
        periods=(1, 2, 5, 10, 25, 50), period_pairs=(ANT_PAIR, WALKER_PAIR, CHEETAH_PAIR),
        quality_stages=(500_000, 1_000_000, 2_000_000, 5_000_000),
        trajectory_stages=(100_000, 300_000, 1_000_000),
        trajectory_episodes=5, eval_episodes=10,
    ),
}


@dataclass(frozen=True)
class MethodSpec:
    """One of the paper's methods as hatrl methods: what pretrains on the source, what trains on the target."""

    key: str
    """The method's key: ``--methods`` takes it, manifests record it and the report's claims name series by it
    (hat, mcp, finetune, scratch, option-critic, mlsh; the ablation's variants: :data:`ABLATION_VARIANTS`).
    Job ids are named by the hatrl methods instead, so equal runs are shared across keys."""
    label: str
    """The paper's name, for legends and tables."""
    pretrain: str | None
    """hatrl method of the pretraining run; None: no pretraining (Scratch)."""
    transfer: str | None
    """hatrl method on the target task (``hatrl transfer``, or ``hatrl train`` when ``pretrain`` is None)."""
    pretrain_kwargs: dict[str, Any] = field(default_factory=dict)
    transfer_kwargs: dict[str, Any] = field(default_factory=dict)
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    """Policy kwargs of the first run of the arm (the pretraining, or Scratch's run); a transfer builds its kept
    networks as its source did, so it gets the same. Non-empty ones are part of the job ids."""
    transfer_ppo: dict[str, Any] | None = None
    """The PPO fields of the arm's transfer instead of the scale's :attr:`Scale.transfer_ppo` for its hatrl
    method; ``{}``: the scale's own PPO, as the pretraining ran it. None: the scale's transfer settings."""


FLAT_LOG_STD_INIT = round(math.log(0.5), 3)
"""Initial log-std of every method whose actions come from one Gaussian (Finetune's and Scratch's flat policy,
Option-Critic's options, MLSH's sub-policies): -0.693, a std of 0.5, **the composite's initial std**. HAT's and
MCP's composite starts from 8 primitives of std 1 under gates w = sigmoid(0) = 0.5, a precision of
sum(w / sigma^2) = 4, i.e. std 0.5; SB3/CleanRL's flat default is std 1 (``log_std_init`` 0). The comparison must
not turn on the initial noise: on the ant tasks unit noise costs more control penalty than the survival bonus
earns, and the flat baselines at std 1 learned to end episodes early (quick scale, TransAntContinuousGoal:
``benchmarks/results/flat_noise_ant.md``). So the experiments start every method at the same std; ``hatrl train``
keeps the SB3 default for a flat policy."""

_FLAT = {"log_std_init": FLAT_LOG_STD_INIT}

PAPER_METHODS: dict[str, MethodSpec] = {m.key: m for m in (
    MethodSpec("hat", "HAT", "hat", "hat"),
    MethodSpec("mcp", "MCP", "mcp", "mcp"),
    MethodSpec("finetune", "Finetune", "gaussian", "finetune", policy_kwargs=_FLAT),
    MethodSpec("scratch", "Scratch", None, "gaussian", policy_kwargs=_FLAT),
    MethodSpec("option-critic", "Option-Critic", "option-critic", "option-critic", policy_kwargs=_FLAT),
    MethodSpec("mlsh", "MLSH", "mlsh", "mlsh", policy_kwargs=_FLAT),
)}
"""The paper's methods by key, in the order of its figures; all start at the same action noise
(:data:`FLAT_LOG_STD_INIT`). Not :data:`hatrl.methods.METHODS`, the registry of hatrl methods (``--method``):
each paper method is a pretraining and a transfer method of that registry (the table in the module docstring).
The key ``finetune`` is the paper's Finetune baseline, the hatrl method ``finetune`` its transfer half."""

VARIANT_METHODS: dict[str, MethodSpec] = {m.key: m for m in (
    MethodSpec("hat-keep", "HAT, source gating", "hat", "hat",
               transfer_kwargs={"keep_gating": True, "keep_goal_norm": True}),
    MethodSpec("finetune-base", "Finetune, the pretraining's PPO", "gaussian", "finetune", policy_kwargs=_FLAT,
               transfer_ppo={}),
)}
"""Transfer variants of ours beyond the paper, run only when asked for (``--methods hat,hat-keep``; the demo runs
``hat-keep``); the report shows them beside the paper's methods and judges no claim of the paper on them.
``hat-keep``: HAT's transfer keeping the source's gating network and the goal statistics it was trained on, where
the paper re-initializes the gating (``src/hatrl/methods/hat.py``): at small budgets re-learning the steering is
what the composite's transfer pays for (``benchmarks/results/transfer_preview.md``). ``finetune-base``: Finetune
with the pretraining's PPO (lr 2e-5) where the scale gives Finetune its tuned transfer rate; the tuning chose the
rate by the skill at 250k steps, and this arm shows what the other rate reaches at the whole budget (its runs are
the ones Finetune made before the transfer settings existed)."""


def method_spec(key: str) -> MethodSpec:
    """The paper's method or our variant of key ``key``."""
    return PAPER_METHODS[key] if key in PAPER_METHODS else VARIANT_METHODS[key]


@dataclass(frozen=True)
class Rollout:
    """Policy rollouts recorded after training (plotting never trains, so rollouts are jobs of the sweep)."""

    kind: str
    """``evaluate``: deterministic episodes with the task's measures (``evaluate-source``: the same, of the
    pretrained policy on its source task); ``goal``: torso xy toward one fixed goal; ``random-weights``: torso xy
    under random gating weights."""
    of: str = "run"
    """Which run of the arm is rolled out: ``run`` (the arm's final run) or ``pretrain``."""
    params: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Arm:
    """One curve of a figure, for every seed: pretrain ``method.pretrain`` on ``source`` for ``pretrain_steps``
    (unless Scratch), then train ``method.transfer`` on ``target`` for ``transfer_steps`` (unless pretraining
    only, ``target`` None)."""

    panel: str
    """The figure panel / table block the arm belongs to (usually the target task)."""
    label: str
    """Legend label."""
    method: MethodSpec
    source: str | None
    target: str | None
    pretrain_steps: int
    transfer_steps: int
    x: float | None = None
    """The arm's coordinate on the experiment's x axis (arc index, P, pretraining steps, transfer steps)."""
    pretrain_chain: tuple[int, ...] = ()
    """Non-empty: the pretraining is one stage of a staged run with these budgets (primitive quality)."""
    transfer_chain: tuple[int, ...] = ()
    """Non-empty: the transfer is one stage of a staged run with these budgets (trajectories)."""
    rollouts: tuple[Rollout, ...] = ()

    def __post_init__(self) -> None:
        if self.method.pretrain is None and self.source is not None:
            raise ValueError(f"{self.label}: a Scratch arm has no source task")
        if self.target is None and self.method.pretrain is None:
            raise ValueError(f"{self.label}: an arm needs a pretraining or a target task")


@dataclass(frozen=True)
class Experiment:
    """One of the paper's experiments: its figure, what it claims, and how its arms follow from a scale."""

    name: str
    figure: str
    title: str
    description: str
    arms: Callable[[Scale, tuple[str, ...]], list[Arm]]
    """``(scale, method keys) -> arms``; the method keys default to :attr:`methods`."""
    methods: tuple[str, ...]
    """The method keys the experiment runs by default."""
    variants: tuple[str, ...] = ()
    """Keys of :data:`VARIANT_METHODS` it also runs when ``--methods`` names them."""
    section: str | None = None
    """The report section that renders it (:data:`hatrl.analysis.report.SECTIONS`); None: the one of its name.
    An experiment of another name (one built outside this module) names the section whose figures and claims
    suit it."""


# ------------------------------------------------------------------------------------------------ builders

def _evaluations(m: MethodSpec, s: Scale) -> tuple[Rollout, ...]:
    """The deterministic evaluations of a transfer arm: its final policy on the target task and, unless Scratch,
    its pretrained policy on the source task (did the source get learned? what the transfer starts from)."""
    if s.eval_episodes <= 0:
        return ()
    ev = (Rollout("evaluate", params={"episodes": s.eval_episodes}),)
    if m.pretrain is not None:
        ev += (Rollout("evaluate-source", of="pretrain", params={"episodes": s.eval_episodes}),)
    return ev


def _transfer_arm(m: MethodSpec, source: str, target: str, s: Scale, panel: str, x: float | None = None,
                  label: str | None = None) -> Arm:
    return Arm(panel=panel, label=label or m.label, method=m, source=None if m.pretrain is None else source,
               target=target, pretrain_steps=s.pretrain_steps, transfer_steps=s.transfer_steps, x=x,
               rollouts=_evaluations(m, s))


def _comparison(s: Scale, methods: tuple[str, ...]) -> list[Arm]:
    return [_transfer_arm(method_spec(k), src, tgt, s, panel=tgt) for src, tgt in s.comparison_pairs for k in methods]


def _transfer_range(s: Scale, methods: tuple[str, ...]) -> list[Arm]:
    return [_transfer_arm(PAPER_METHODS[k], ARC_SOURCE, arc, s, panel=arc, x=float(i))
            for i, arc in enumerate(ARCS, start=1) for k in methods]


def _period(s: Scale, methods: tuple[str, ...]) -> list[Arm]:
    if "hat" not in methods:
        return []
    hat = PAPER_METHODS["hat"]
    arms = []
    for src, tgt in s.period_pairs:
        for p in s.periods:
            m = replace(hat, transfer_kwargs={"period": p})
            arms.append(_transfer_arm(m, src, tgt, s, panel=tgt, x=float(p), label=f"HAT P={p}"))
    return arms


ABLATION_VARIANTS: tuple[MethodSpec, ...] = (
    PAPER_METHODS["hat"],
    MethodSpec("hat-no-dr", "HAT w/o DR", "hat", "hat", pretrain_kwargs={"alpha": 0.0}),
    MethodSpec("hat-no-ur", "HAT w/o UR", "hat", "hat", pretrain_kwargs={"beta": 0.0}),
    # alpha = beta = 0 is exactly MCP's pretraining (same policy, same J_RL), so the mcp run is reused.
    MethodSpec("hat-no-dr-ur", "HAT w/o DR, UR", "mcp", "hat"),
)
"""The ablation's pretraining variants, each with a key of its own (the report's claims name them by it); every
variant transfers with HAT."""
RANDOM_WEIGHT_VARIANTS = ("hat", "hat-no-dr", "hat-no-dr-ur")
"""The ablation's variants whose primitives are rolled out under random gating weights on the ant."""


def _ablation(s: Scale, methods: tuple[str, ...]) -> list[Arm]:
    if "hat" not in methods:
        return []
    arms = []
    src, tgt = WALKER_PAIR
    for m in ABLATION_VARIANTS:
        arms.append(_transfer_arm(m, src, tgt, s, panel=tgt))
    rw = Rollout("random-weights", of="pretrain",
                 params={"samples": s.random_weight_samples, "steps": s.random_weight_steps})
    src = ANT_PAIR[0]
    for m in ABLATION_VARIANTS:
        if m.key in RANDOM_WEIGHT_VARIANTS:
            arms.append(Arm(panel=f"{src} (random w)", label=m.label, method=replace(m, transfer=None), source=src,
                            target=None, pretrain_steps=s.pretrain_steps, transfer_steps=0, rollouts=(rw,)))
    return arms


def _primitive_quality(s: Scale, methods: tuple[str, ...]) -> list[Arm]:
    src, tgt = ANT_PAIR
    return [Arm(panel=tgt, label=PAPER_METHODS[k].label, method=PAPER_METHODS[k], source=src, target=tgt,
                pretrain_steps=b, transfer_steps=s.transfer_steps, x=float(b), pretrain_chain=s.quality_stages,
                rollouts=_evaluations(PAPER_METHODS[k], s))
            for k in methods for b in s.quality_stages]


def _trajectories(s: Scale, methods: tuple[str, ...]) -> list[Arm]:
    goal = Rollout("goal", params={"theta": TRAJECTORY_THETA, "episodes": s.trajectory_episodes})
    return [Arm(panel=TRAJECTORY_ARC, label=PAPER_METHODS[k].label, method=PAPER_METHODS[k], source=ARC_SOURCE,
                target=TRAJECTORY_ARC, pretrain_steps=s.pretrain_steps, transfer_steps=b, x=float(b),
                transfer_chain=s.trajectory_stages, rollouts=(goal,))
            for k in methods for b in s.trajectory_stages]


ALL_METHODS = tuple(PAPER_METHODS)
EXPERIMENTS: dict[str, Experiment] = {e.name: e for e in (
    Experiment("comparison", "Fig. 4", "Transfer on the three task pairs",
               "Every method pretrained on the source task and transferred to the target (Scratch trains on the "
               "target only). Paper: HAT learns fastest and ends highest on every target task.",
               _comparison, ALL_METHODS, variants=tuple(VARIANT_METHODS)),
    Experiment("transfer-range", "Fig. 3b,c", "Transfer range: arcs 1-4 from the arc [-π/4, π/4]",
               "Pretraining on goals in [-π/4, π/4], transfer to arcs ever farther from it. Paper: MCP is good on "
               "near arcs and falls below Finetune on arc 4; HAT stays on top across the range.",
               _transfer_range, ALL_METHODS),
    Experiment("period", "Fig. 5", "HAT's alternation period P",
               "HAT transferred with several periods P; return normalized by the best P per task. Paper: "
               "performance is insensitive to P.", _period, ("hat",)),
    Experiment("ablation", "Fig. 7", "Ablation of DR and UR",
               "HAT pretrained with and without the diversity (DR, alpha) and utilization (UR, beta) "
               "regularizers, transferred with HAT on the walker; on the ant, torso trajectories of the "
               "pretrained primitives under random gating weights. Paper: both regularizers help; DR makes the "
               "primitives' behaviours diverse.", _ablation, ("hat",)),
    Experiment("primitive-quality", "Fig. 6", "Transfer from primitives of increasing quality",
               "Transfers from checkpoints along one pretraining run (run in stages). Paper: HAT improves "
               "weak primitives during transfer, while MCP is bounded by them.", _primitive_quality,
               ("hat", "mcp")),
    Experiment("trajectories", "Fig. 3d", "Ant trajectories toward a fixed goal of arc 3",
               "Torso xy toward one fixed goal of transfer arc 3 at several points of the transfer. Paper: HAT "
               "reaches the goal behind the ant, MCP's frozen primitives do not.", _trajectories, ("hat", "mcp")),
)}
"""The paper's experiments, by name (``hatrl experiment NAME``)."""


def get_scale(name: str, seeds: int | None = None) -> Scale:
    """The named scale, with ``seeds`` overriding its seed count."""
    if name not in SCALES:
        raise ConfigError(f"unknown --scale {name!r}; choose one of: {', '.join(SCALES)}")
    s = SCALES[name]
    return s if seeds is None else replace(s, seeds=seeds)


def get_experiments(name: str) -> list[Experiment]:
    """``[the experiment]`` for a name, or all six for ``all``."""
    if name == "all":
        return list(EXPERIMENTS.values())
    if name not in EXPERIMENTS:
        raise ConfigError(f"unknown experiment {name!r}; choose one of: {', '.join(EXPERIMENTS)}, all")
    return [EXPERIMENTS[name]]


def select_methods(exp: Experiment, methods: tuple[str, ...] | None) -> tuple[str, ...]:
    """The experiment's methods, restricted to ``methods`` when given (unknown keys are an error)."""
    if methods is None:
        return exp.methods
    unknown = set(methods) - set(PAPER_METHODS) - set(VARIANT_METHODS)
    if unknown:
        raise ConfigError(f"unknown --methods {sorted(unknown)}; choose from: {', '.join(PAPER_METHODS)} (the "
                          f"paper's) or {', '.join(VARIANT_METHODS)} (variants of ours, in the comparison)")
    return tuple(m for m in (*exp.methods, *exp.variants) if m in methods)


def fmt_steps(n: int) -> str:
    """``150000 -> '150k'``, ``1000000 -> '1M'``, ``2500000 -> '2.5M'`` (job ids and labels)."""
    if n >= 1_000_000 and n % 100_000 == 0:
        v = n / 1_000_000
        return f"{v:g}M"
    if n >= 1000 and n % 1000 == 0:
        return f"{n // 1000}k"
    return str(n)


def updates(steps: int, n_steps: int) -> int:
    """PPO updates in ``steps`` env steps (with one env)."""
    return max(1, math.floor(steps / n_steps))
