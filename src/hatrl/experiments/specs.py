"""The paper's six experiments as data: arms, and the experiments built from them at a scale.

An **arm** is one curve (or one point of a curve) of a figure: a method (:mod:`hatrl.paper`) pretrained on a
source task and transferred to a target task (or trained from scratch on the target, or only pretrained), for
every seed. An **experiment** is a named list of arms built from a :class:`~hatrl.experiments.scales.Scale`
(budgets, seeds and settings: :mod:`hatrl.experiments.scales`); :mod:`hatrl.experiments.jobs` turns arms into the
job graph, in which equal pretraining runs are one job.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from hatrl.envs import ANT_GOAL_ARCS
from hatrl.errors import ConfigError
from hatrl.experiments.scales import ANT_PAIR, WALKER_PAIR, Scale
from hatrl.paper import (
    ABLATION_VARIANTS,
    PAPER_EXPERIMENTS,
    PAPER_METHODS,
    VARIANT_METHODS,
    MethodSpec,
    method_spec,
)

ARC_SOURCE = "AntArcPretrain"
ARCS = ("AntArc1", "AntArc2", "AntArc3", "AntArc4")
TRAJECTORY_ARC = "AntArc3"
TRAJECTORY_THETA = 0.5 * sum(ANT_GOAL_ARCS[TRAJECTORY_ARC])
"""The fixed goal direction of the trajectories experiment: the middle of arc 3 (2π/3, behind-left)."""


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
    """Keys of :data:`~hatrl.paper.VARIANT_METHODS` it also runs when ``--methods`` names them."""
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


def transfer_arm(m: MethodSpec, source: str, target: str, s: Scale, panel: str, x: float | None = None,
                 label: str | None = None) -> Arm:
    """The arm of method ``m`` pretrained on ``source`` (unless Scratch: no source) and trained on ``target`` at
    scale ``s``'s budgets, in figure panel ``panel`` at ``x``, labelled ``label`` (default the method's), with its
    deterministic evaluations (the final policy on the target; the pretrained one on the source)."""
    return Arm(panel=panel, label=label or m.label, method=m, source=None if m.pretrain is None else source,
               target=target, pretrain_steps=s.pretrain_steps, transfer_steps=s.transfer_steps, x=x,
               rollouts=_evaluations(m, s))


def _comparison(s: Scale, methods: tuple[str, ...]) -> list[Arm]:
    return [transfer_arm(method_spec(k), src, tgt, s, panel=tgt) for src, tgt in s.comparison_pairs for k in methods]


def _transfer_range(s: Scale, methods: tuple[str, ...]) -> list[Arm]:
    return [transfer_arm(PAPER_METHODS[k], ARC_SOURCE, arc, s, panel=arc, x=float(i))
            for i, arc in enumerate(ARCS, start=1) for k in methods]


def _period(s: Scale, methods: tuple[str, ...]) -> list[Arm]:
    if "hat" not in methods:
        return []
    hat = PAPER_METHODS["hat"]
    arms = []
    for src, tgt in s.period_pairs:
        for unit in s.period_units:
            for p in s.periods:
                if unit == "update":  # (the default unit: its job ids as before the units)
                    m, panel, label = replace(hat, transfer_kwargs={"period": p}), tgt, f"HAT P={p}"
                else:
                    m = replace(hat, transfer_kwargs={"period": p, "period_unit": unit})
                    panel, label = f"{tgt}, P in gradient steps", f"HAT P={p} steps"
                arms.append(transfer_arm(m, src, tgt, s, panel=panel, x=float(p), label=label))
    return arms


RANDOM_WEIGHT_VARIANTS = ("hat", "hat-no-dr", "hat-no-dr-ur")
"""The ablation's variants whose primitives are rolled out under random gating weights on the ant."""


def _ablation(s: Scale, methods: tuple[str, ...]) -> list[Arm]:
    if "hat" not in methods:
        return []
    arms = []
    src, tgt = WALKER_PAIR
    for m in ABLATION_VARIANTS:
        arms.append(transfer_arm(m, src, tgt, s, panel=tgt))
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
_PLANS: dict[str, tuple[Callable[[Scale, tuple[str, ...]], list[Arm]], tuple[str, ...], tuple[str, ...]]] = {
    "comparison": (_comparison, ALL_METHODS, tuple(VARIANT_METHODS)),
    "transfer-range": (_transfer_range, ALL_METHODS, ()),
    "period": (_period, ("hat",), ()),
    "ablation": (_ablation, ("hat",), ()),
    "primitive-quality": (_primitive_quality, ("hat", "mcp"), ()),
    "trajectories": (_trajectories, ("hat", "mcp"), ()),
}
"""Each experiment's arms, default method keys and variants; its figure, title and claim: :data:`PAPER_EXPERIMENTS`."""
EXPERIMENTS: dict[str, Experiment] = {
    name: Experiment(pe.name, pe.figure, pe.title, pe.description, arms, methods, variants=variants)
    for name, pe in PAPER_EXPERIMENTS.items() for arms, methods, variants in (_PLANS[name],)}
"""The paper's experiments, by name (``hatrl experiment NAME``)."""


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

