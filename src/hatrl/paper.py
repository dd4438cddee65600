"""The paper's methods as hatrl methods: the table the experiments plan their arms from and the report names its
series by.

A :class:`MethodSpec` is one of the paper's methods (or a variant of ours) as a pair of hatrl methods (``hatrl
methods``): what pretrains on the source task, what trains on the target task. How the paper's names map:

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

Data only (no torch, no method's module): the experiments (:mod:`hatrl.experiments.specs`) and the report
(:mod:`hatrl.analysis.report`) both read it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any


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
    """The PPO fields of the arm's transfer instead of the scale's :attr:`~hatrl.experiments.scales.Scale.transfer_ppo`
    for its hatrl method; ``{}``: the scale's own PPO, as the pretraining ran it. None: the scale's transfer
    settings."""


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
               transfer_kwargs={"keep_gating": True, "keep_goal_norm": True, "gating_start": "uniform"}),
    MethodSpec("hat-uniform", "HAT, uniform fresh gates", "hat", "hat", transfer_kwargs={"gating_start": "uniform"}),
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
the ones Finetune made before the transfer settings existed). ``hat-uniform``: HAT's transfer with its fresh gates
started uniform (every gate at ``gating_init_weight``) where the scale starts them at the source gating's average
blend (``gating_start``, ``docs/decisions/transfer-settings.md``): its runs are the HAT runs made before that
setting. ``hat-keep`` states ``gating_start="uniform"``: it keeps the source's gating, which no start applies to."""


def method_spec(key: str) -> MethodSpec:
    """The paper's method or our variant of key ``key``."""
    return PAPER_METHODS[key] if key in PAPER_METHODS else VARIANT_METHODS[key]


ABLATION_VARIANTS: tuple[MethodSpec, ...] = (
    PAPER_METHODS["hat"],
    MethodSpec("hat-no-dr", "HAT w/o DR", "hat", "hat", pretrain_kwargs={"alpha": 0.0}),
    MethodSpec("hat-no-ur", "HAT w/o UR", "hat", "hat", pretrain_kwargs={"beta": 0.0}),
    # alpha = beta = 0 is exactly MCP's pretraining (same policy, same J_RL), so the mcp run is reused.
    MethodSpec("hat-no-dr-ur", "HAT w/o DR, UR", "mcp", "hat"),
)
"""The ablation's pretraining variants, each with a key of its own (the report's claims name them by it); every
variant transfers with HAT."""


@dataclass(frozen=True)
class PaperExperiment:
    """One of the paper's five experiments (and its trajectories figure) as the experiments plan it and the report
    titles it: ``hatrl experiment NAME``."""

    name: str
    figure: str
    title: str
    description: str
    """What runs, then ``Paper: `` and what the paper claims of it (:attr:`claim`)."""
    targets: tuple[str, ...] = ()
    """The target tasks (the report's panels) whose results the claim needs, where it names them ("on every target
    task"); empty: the experiment's own panels, whatever they are."""

    @property
    def claim(self) -> str:
        """The paper's claim, as the description words it after ``Paper:`` (no final period)."""
        return self.description.split("Paper: ", 1)[-1].rstrip(".")


PAPER_EXPERIMENTS: dict[str, PaperExperiment] = {e.name: e for e in (
    PaperExperiment("comparison", "Fig. 4", "Transfer on the three task pairs",
                    "Every method pretrained on the source task and transferred to the target (Scratch trains on "
                    "the target only). Paper: HAT learns fastest and ends highest on every target task.",
                    targets=("TransAntContinuousGoal", "WalkerHalfSlope", "HalfCheetahTerrace")),
    PaperExperiment("transfer-range", "Fig. 3b,c", "Transfer range: arcs 1-4 from the arc [-π/4, π/4]",
                    "Pretraining on goals in [-π/4, π/4], transfer to arcs ever farther from it. Paper: MCP is "
                    "good on near arcs and falls below Finetune on arc 4; HAT stays on top across the range."),
    PaperExperiment("period", "Fig. 5", "HAT's alternation period P",
                    "HAT transferred with several periods P; return normalized by the best P per task. Paper: "
                    "performance is insensitive to P."),
    PaperExperiment("ablation", "Fig. 7", "Ablation of DR and UR",
                    "HAT pretrained with and without the diversity (DR, alpha) and utilization (UR, beta) "
                    "regularizers, transferred with HAT on the walker; on the ant, torso trajectories of the "
                    "pretrained primitives under random gating weights. Paper: both regularizers help; DR makes the "
                    "primitives' behaviours diverse."),
    PaperExperiment("primitive-quality", "Fig. 6", "Transfer from primitives of increasing quality",
                    "Transfers from checkpoints along one pretraining run (run in stages). Paper: HAT improves "
                    "weak primitives during transfer, while MCP is bounded by them."),
    PaperExperiment("trajectories", "Fig. 3d", "Ant trajectories toward a fixed goal of arc 3",
                    "Torso xy toward one fixed goal of transfer arc 3 at several points of the transfer. Paper: HAT "
                    "reaches the goal behind the ant, MCP's frozen primitives do not."),
)}
"""The paper's experiments by name: their figure, title and claim (data; :mod:`hatrl.experiments.specs` plans
them, the report lists the claims of those a results directory lacks as not run)."""
