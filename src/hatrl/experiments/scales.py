"""How big, and at which settings, the paper's experiments run: :class:`Scale`, the calibrated settings the
``standard`` scale reads from the ``standard`` preset, and :data:`SCALES`.

Budgets (see :data:`SCALES`), and why. What each scale costs (``hatrl experiment NAME --dry-run`` estimates from
:mod:`hatrl.experiments.costs`) is in
``benchmarks/results/experiment_costs.md``.

* ``paper``: 10 seeds and 1M transfer env steps, as the paper. **Pretraining 5M env steps** per run: the
  supplementary that would hold the paper's pretraining budget is not public. Flat PPO at these settings is still
  improving on the ant at 1M steps and flattens within a few million; the 8-primitive composite learns more
  slowly (more parameters, one gate per primitive), and primitives that have not converged would confound every
  transfer comparison (primitive quality is itself an experiment, with stages 0.5M, 1M, 2M, 5M from barely
  walking to converged). 5x the transfer budget is the margin; it is also most of the cost (pretraining is most
  of the env steps): a cluster's job (``--backend ray``).
* ``standard``: the scale at which the skills are learned, in versions of its settings (:data:`STANDARD_VERSIONS`:
  ``standard-v1``, the first calibration, and ``standard-v2``, the same budgets at about half the CPU per env step;
  ``standard`` is the current one). **The calibrated settings**
  (:data:`CALIBRATED_PPO`, :data:`CALIBRATED_POLICIES`, :data:`CALIBRATED_METHODS`: the flat policy walks to 9.7
  goals per episode on the ant at 1M steps under them, and HAT with DR and UR on reaches its skill by 1.5M;
  ``benchmarks/results/calibration.md``), **2M pretraining** (the composite's 1.5M plus a margin, the flat policy's
  curve still rising there), **1M transfer** as the paper, **5 seeds**. The period sweep on the ant pair only (P = 1,
  5, 20, in PPO updates and in gradient steps, the paper's unit); primitive quality at 0.5M, 1M, 2M. The quick and
  paper scales keep hatrl's default PPO and networks, under which their results were made (``results/quick``).
* ``quick``: what a 2-core machine does. **3 seeds** (the fewest for which a bootstrap CI means anything),
  **300k pretraining, 200k transfer** env steps (97 PPO updates; HAT's P = 5 alternation gets ~10 cycles): the
  comparison on the ant pair fits in about an hour on 2 workers, every experiment together (shared pretrainings
  run once) in a night. The period sweep runs on the ant pair only at this scale (P = 1, 5, 20).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from typing import Any

from hatrl.errors import ConfigError
from hatrl.presets import canonical, preset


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
    period_units: tuple[str, ...] = ("update",)
    """The units the period experiment counts P in, each its own panel: ``"update"`` (PPO updates per phase,
    hatrl's default) and/or ``"step"`` (minibatch gradient steps, the paper's wording: "the number of the gradient
    steps before switching"); the same P values in each (the paper's figure's values are not public)."""
    eval_episodes: int = 5
    """Deterministic evaluation episodes of every final policy of the comparison, transfer-range, period and
    primitive-quality experiments, and of every pretrained policy they start from on its source task (``hatrl
    evaluate``'s measures: what the returns are made of, e.g. goals reached or distance)."""
    random_weight_samples: int = 8
    """Gating-weight vectors w ~ U(0, 1)^k sampled per pretrained policy (ablation, ant)."""
    random_weight_steps: int = 200
    """Environment steps per random-weight rollout (10 s of simulated time at dt 0.05)."""
    n_steps: int = 2048
    """PPO rollout length per env (one update = ``n_steps * n_envs`` env steps)."""
    n_envs: int = 1
    """Envs per run, stepped together: the rollout's policy calls are batched over them, which is most of what an
    env step costs outside the simulator at batch 1 (``benchmarks/results/rollout_cost.md``). Every budget stays
    in env steps summed over the envs; a change of ``n_envs`` at equal ``n_steps * n_envs`` changes the
    rollout's episodes' interleaving, so it is a change of settings (part of the scale's identity and of every
    run's config)."""
    ppo: dict[str, Any] = field(default_factory=dict)
    """Other PPOConfig fields for every run (empty: hatrl's defaults, the SB3/CleanRL MuJoCo settings)."""
    family_ppo: dict[str, dict[str, Any]] = field(default_factory=dict)
    """PPOConfig fields by policy family (:func:`~hatrl.presets.policy_family`) over :attr:`ppo` and under
    :attr:`task_ppo`, for every run of a method of that family (a pretraining, a transfer, Scratch): e.g. the
    composite's annealed learning rate. Part of the job ids only through the configs, as :attr:`task_ppo`."""
    policy_kwargs: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Policy kwargs of every run by policy family (:func:`~hatrl.presets.policy_family`: ``"flat"`` for the methods
    whose actions come from one Gaussian network, ``"composite"`` for HAT's and MCP's): the scale's calibration of the
    networks. Where it sets a key it wins over the method spec's :attr:`~hatrl.paper.MethodSpec.policy_kwargs` (whose
    one key today, the flat methods' initial noise, is itself a calibration). Non-empty ones are part of the job ids."""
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
    method spec's own :attr:`~hatrl.paper.MethodSpec.pretrain_kwargs` (an ablation's ``alpha = 0`` still wins)."""
    transfer_kwargs: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Transfer method kwargs by hatrl transfer method (e.g. ``{"hat": {"keep_critic": True}}``) for every
    transfer at this scale (not Scratch), under the method spec's own :attr:`~hatrl.paper.MethodSpec.transfer_kwargs` (a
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
        if self.n_envs < 1 or self.n_steps < 1:
            raise ConfigError(f"a scale's n_steps and n_envs must be >= 1, got {self.n_steps} and {self.n_envs}")
        if self.pretrain_seed is not None and self.pretrain_seed < 0:
            raise ConfigError(f"pretrain_seed must be None or >= 0, got {self.pretrain_seed}")
        bad = [k for k in self.pretrained
               if not re.fullmatch(r"[^/]+/[^/]+(/seed[0-9]+)?", k)]
        if bad:
            raise ConfigError(f"pretrained keys are '<source task>/<hatrl method>' or '<source task>/<hatrl "
                              f"method>/seed<N>', e.g. 'AntContinuousGoal/hat/seed0'; got {bad}")


ANT_PAIR = ("AntContinuousGoal", "TransAntContinuousGoal")
WALKER_PAIR = ("WalkerTerrain", "WalkerHalfSlope")
CHEETAH_PAIR = ("HalfCheetahWall", "HalfCheetahTerrace")
"""The (source, target) task pairs of the comparison, by their short names."""

STANDARD_VERSIONS = ("standard-v1", "standard-v2")
"""The versions of the standard scale's settings, each a preset of ``src/hatrl/presets.toml`` and a scale of its
name: ``standard-v1``, the first calibration, which made the committed results (1 env, minibatch 32, 10 epochs);
``standard-v2``, the cost study's settings at about half the CPU per env step (8 envs x 64 steps, minibatch 128, 5
epochs, lr x8, the composite's annealed: ``benchmarks/results/cost_study.md``). ``--scale standard`` is the version
the ``standard`` preset names (:data:`STANDARD`). A version's results go to a results directory of their own
(``results/standard`` holds standard-v1's): the job ids of two versions are the same and their configs differ."""
STANDARD = canonical("standard")
"""The current version: what ``--scale standard`` and a plain ``hatrl train`` on a hatrl task run."""

_STANDARD = preset(STANDARD)
"""The current version's preset (``src/hatrl/presets.toml``): the one place its values are written; the scale reads
them here, and ``hatrl train`` on a hatrl task gets the same (why each value:
``docs/decisions/calibrated-settings.md``)."""
CALIBRATED_PPO: dict[str, Any] = {k: v for k, v in _STANDARD["ppo"].items() if k != "n_steps"}
"""The current version's common PPO (``n_steps`` is :attr:`Scale.n_steps`); standard-v1's, the same for every
method: rl-baselines3-zoo's PPO for Ant at 512 steps, under which flat PPO learns the ant's and the cheetah's skills
within 1M steps where hatrl's default PPO collapses its noise and learns neither."""

CALIBRATED_POLICIES: dict[str, dict[str, Any]] = _STANDARD["policy"]
"""The calibrated networks by :func:`~hatrl.presets.policy_family` (the same in every version): the zoo's 256x256
ReLU Gaussian at initial std exp(-2) for every flat method; the composite with one log-std parameter per primitive
and action dimension, the flat policy's critic, gates rescaled to a fixed sum whose output layer starts at gain 1,
and primitives at log-std -2 + ln(4)/2, so that 8 gates of 1/2 start the composite at the flat policy's std
exp(-2)."""

MLSH_ROLLOUT_STEPS = 2048
"""The rollout MLSH's schedule is counted in (openai/mlsh's Ant runs: ``--num_rollouts 2000`` env steps per
update; hatrl's default ``n_steps`` 2048): :func:`mlsh_schedule` keeps a master's lifetime in env steps."""


def mlsh_schedule(n_steps: int, warmup: int = 20, joint: int = 30) -> dict[str, int]:
    """MLSH's ``warmup_updates``/``joint_updates`` for PPO updates of ``n_steps`` env steps (summed over the
    envs), so that a master lives as many env steps as in MLSH (20 + 30 updates of ~2000 steps, ~100k steps per
    task sample) whatever the update size: 80 + 120 at the calibrated 512. Counted in updates at 512 steps, the
    defaults gave the master a quarter of MLSH's experience before each reset (25.6k steps) and the sub-policies
    four times as many resets."""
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
"""The walker pair's PPO in the current version (standard-v1: on :data:`CALIBRATED_PPO`'s 512 steps and minibatch
32): rl-baselines3-zoo's Walker2d settings, under which the ant's settings fall on WalkerTerrain's first slope."""
WALKER_POLICIES: dict[str, dict[str, Any]] = _WALKER["policy"]
"""The walker pair's networks: SB3's default 64x64 tanh actor and critic at initial std 1, the composite at the
same sizes with its 8 primitives at log-std ln(4)/2 under gates of 1/2."""
WALKER_TASK_KWARGS: dict[str, Any] = _WALKER["env"]
"""The walker pair's terrain: slopes ramped in over the first 10 m past the flat start (``slope_ramp``)."""

TRANSFER_PPO: dict[str, dict[str, Any]] = {m: t["ppo"] for m, t in _STANDARD.get("transfer", {}).items()
                                           if t.get("ppo")}
"""The current version's transfer PPO by hatrl transfer method (the preset's ``transfer.<method>.ppo``), over the
pretraining's PPO; chosen on tuning seeds by ``benchmarks/transfer_study.py``; why each value:
``docs/decisions/transfer-settings.md``."""
TRANSFER_KWARGS: dict[str, dict[str, Any]] = {m: t["method"] for m, t in _STANDARD.get("transfer", {}).items()
                                              if t.get("method")}
"""The current version's transfer method kwargs by hatrl method (the preset's ``transfer.<method>.method``)."""


def standard_scale(version: str) -> Scale:
    """The standard scale at the settings of preset ``version`` (one of :data:`STANDARD_VERSIONS`): the
    budgets, seeds and experiment design of every version alike (below), the settings the preset's."""
    p = preset(version)
    tasks, transfer = p.get("tasks", {}), p.get("transfer", {})
    return Scale(
        name=version, seeds=5, pretrain_steps=2_000_000, transfer_steps=1_000_000,
        comparison_pairs=(ANT_PAIR, WALKER_PAIR, CHEETAH_PAIR),
        periods=(1, 5, 20), period_pairs=(ANT_PAIR,), period_units=("update", "step"),
        quality_stages=(500_000, 1_000_000, 2_000_000),
        trajectory_stages=(100_000, 300_000, 1_000_000),
        trajectory_episodes=3, eval_episodes=10,
        n_steps=p["ppo"]["n_steps"], n_envs=p.get("n_envs", 1),
        ppo={k: v for k, v in p["ppo"].items() if k != "n_steps"}, family_ppo=p.get("family_ppo", {}),
        policy_kwargs=p["policy"], method_kwargs=p["method"],
        task_ppo={t: e["ppo"] for t, e in tasks.items() if "ppo" in e},
        task_policy_kwargs={t: e["policy"] for t, e in tasks.items() if "policy" in e},
        task_env_kwargs={t: e["env"] for t, e in tasks.items() if "env" in e},
        transfer_kwargs={m: t["method"] for m, t in transfer.items() if t.get("method")},
        transfer_ppo={m: t["ppo"] for m, t in transfer.items() if t.get("ppo")},
    )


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
    "paper": Scale(
        name="paper", seeds=10, pretrain_steps=5_000_000, transfer_steps=1_000_000,
        comparison_pairs=(ANT_PAIR, WALKER_PAIR, CHEETAH_PAIR),
        periods=(1, 2, 5, 10, 25, 50), period_pairs=(ANT_PAIR, WALKER_PAIR, CHEETAH_PAIR),
        period_units=("update", "step"),
        quality_stages=(500_000, 1_000_000, 2_000_000, 5_000_000),
        trajectory_stages=(100_000, 300_000, 1_000_000),
        trajectory_episodes=5, eval_episodes=10,
    ),
}
_VERSIONS = {v: standard_scale(v) for v in STANDARD_VERSIONS}
SCALES = {"tiny": SCALES["tiny"], "quick": SCALES["quick"], "standard": _VERSIONS[STANDARD], **_VERSIONS,
          "paper": SCALES["paper"]}
"""``standard`` is the current version (its ``name`` says which: what every manifest and report records)."""


def get_scale(name: str, seeds: int | None = None) -> Scale:
    """The named scale, with ``seeds`` overriding its seed count."""
    if name not in SCALES:
        raise ConfigError(f"unknown --scale {name!r}; choose one of: {', '.join(SCALES)}")
    s = SCALES[name]
    return s if seeds is None else replace(s, seeds=seeds)

