"""`make demo`: the main job at small scale — the comparison experiment on the ant pair, shrunk to fit ~15 minutes
on a 2-core machine.

HAT pretrains its primitives on ``AntContinuousGoal`` (goals in front) and transfers to
``TransAntContinuousGoal`` (goals behind), beside MCP (same pretraining without DR/UR, primitives frozen on
transfer) and Scratch (flat PPO on the target only). It is the ``comparison`` experiment with one seed and short
budgets, run by the same sweep runner (two worker processes), so the demo exercises the whole pipeline —
job graph, shared pretraining, resumable sweep, figures, report — and rerunning it skips what is done.

One seed and ~10^5 steps are far too little to reproduce the paper's numbers (the report's claims say
"insufficient data"); ``hatrl experiment comparison --scale quick`` is the real run.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

from hatrl.errors import ConfigError
from hatrl.experiments.specs import ANT_PAIR, EXPERIMENTS, SCALES, Scale

DEMO_TRANSFER_STEPS = 100_000
"""Transfer and Scratch budget (48 PPO updates of 2048 steps: HAT's alternation, P = 5, gets ~5 cycles): small
enough that the two workers (HAT's chain; MCP's chain and Scratch) finish within minutes on an idle 2-core
machine (the measurement: ``benchmarks/results/experiment_costs.md``)."""
DEMO_PRETRAIN_FACTOR = 2
"""Pretraining budget = this times the transfer budget."""
DEMO_METHODS = ("hat", "mcp", "scratch")
"""Keys of :data:`hatrl.experiments.specs.PAPER_METHODS`: HAT, the baseline it extends, and no transfer at all."""


def demo_scale(steps: int | None = None) -> Scale:
    """The demo's scale: one seed, the ant pair, ``steps`` transfer steps (default DEMO_TRANSFER_STEPS)."""
    t = steps or DEMO_TRANSFER_STEPS
    if t < 2048:
        raise ConfigError(f"--steps must be at least one PPO rollout (2048), got {t}")
    return replace(SCALES["quick"], name="demo", seeds=1, pretrain_steps=DEMO_PRETRAIN_FACTOR * t,
                   transfer_steps=t, comparison_pairs=(ANT_PAIR,), checkpoint_every=5)


def run_demo(out: Path, steps: int | None = None, quiet: bool = False) -> int:
    """Run (or resume) the demo sweep into ``out``, write its report; print where it is. Returns the exit status."""
    from hatrl.experiments.suite import run_experiments

    scale = demo_scale(steps)
    print(f"demo: {', '.join(DEMO_METHODS)} on {ANT_PAIR[0]} -> {ANT_PAIR[1]}: pretraining {scale.pretrain_steps:,}, "
          f"transfer {scale.transfer_steps:,} env steps, 1 seed, 2 workers -> {out}", file=sys.stderr)
    res = run_experiments([EXPERIMENTS["comparison"]], scale, out, workers=2, methods=DEMO_METHODS,
                          quiet=quiet)
    assert res is not None
    report = Path(out).resolve() / "report.md"
    print(f"demo: report {report}\ndemo: figures {report.parent / 'figures'}")
    return 0 if res.ok else 1

