"""`make demo`: skill transfer on the ant pair in about 15 minutes on a 2-core machine, from the committed
pretrainings.

The pretrainings of the ``standard-v1`` scale (2M env steps on ``AntContinuousGoal``, goals in front; HAT with DR
and UR, MCP without) are committed packed under ``pretrained/ant/`` (:mod:`hatrl.pack`; ``pretrained/README.md``
says how they were made and what they reach). The demo copies them into its results directory and transfers
from them to ``TransAntContinuousGoal`` (goals behind) with that scale's PPO, beside Scratch (flat PPO on
the target only), 2 seeds each, by the same sweep runner as every experiment (two worker processes): job graph,
resumable sweep, figures, report with the paper's claims (listed without a verdict: both seeds of a transfer
share one pretraining, so their spread is the transfer's alone), the task's skill measure (goals
reached per episode) and a GIF of every arm's final policy. Rerunning it skips what is done.

The arms (:data:`DEMO_METHODS`): HAT as the paper transfers it (gating re-initialized), **HAT keeping the
source's gating** (``keep_gating`` and ``keep_goal_norm``: a departure from the paper, shown because at small
budgets it is what transfers the skill: ``benchmarks/results/transfer_preview.md``), MCP (primitives frozen,
gating re-initialized) and Scratch. Both seeds of a transfer start from the one committed pretraining (seed 0),
so they differ in the transfer alone.

What it does not show: the paper's budgets (1M transfer steps, 5 seeds: ``hatrl experiment comparison --scale
standard``), the other baselines, or how the pretraining itself goes. ``hatrl demo --full`` pretrains HAT and MCP
too (2M steps each, about an hour more on 2 cores) instead of copying them.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

from hatrl.errors import ConfigError
from hatrl.experiments.scales import ANT_PAIR, SCALES, Scale
from hatrl.experiments.specs import Experiment, transfer_arm
from hatrl.paper import method_spec

PRETRAINED_DIR = Path(__file__).resolve().parents[2] / "pretrained"
"""The repository's committed packed runs (a source checkout: ``src/hatrl/demo.py`` -> ``pretrained/``)."""
DEMO_PRETRAINED = {"AntContinuousGoal/hat": "ant/hat", "AntContinuousGoal/mcp": "ant/mcp"}
"""The demo's pretrainings by ``"<source>/<hatrl method>"`` (:attr:`~hatrl.experiments.scales.Scale.pretrained`),
under :data:`PRETRAINED_DIR`: the standard scale's seed-0 pretrainings, packed."""
DEMO_TRANSFER_STEPS = 100_000
"""Transfer and Scratch budget: 195 PPO updates of 512 steps (HAT's alternation, P = 5, gets ~20 phases). The
demo's 20 jobs took 19.4 CPU-minutes, ``make demo`` 10.5 minutes and the set-up 1.2 on an idle 2-core AMD EPYC
(the composite's transfers 140-165 s each, Scratch 100-115 s; ``benchmarks/results/demo_time.md``): 150k would
pass 15 minutes with the set-up. At 100k the kept gating reaches 3.8 goals per episode on 2 seeds where the other
arms have 0.1-0.2."""
DEMO_SEEDS = 2
"""Seeds of every transfer, all from the one committed pretraining: a spread of the transfer, on which the report
gives no verdict (:data:`hatrl.analysis.claims.MIN_SEEDS` independent seeds are needed); two keep the demo short."""
DEMO_EVAL_EPISODES = 5
"""Deterministic evaluation episodes of every final policy (and of the pretrained ones on their source task)."""

DEMO_METHODS = ("hat", "hat-keep", "mcp", "scratch")
"""The demo's arms: the paper's HAT, HAT keeping its gating (``hat-keep``,
:data:`~hatrl.paper.VARIANT_METHODS`), MCP and Scratch."""


def _demo_arms(s: Scale, methods: tuple[str, ...]) -> list:
    return [transfer_arm(method_spec(k), *ANT_PAIR, s, panel=ANT_PAIR[1]) for k in methods]


DEMO_EXPERIMENT = Experiment(
    "demo", "Fig. 4 (ant)", "Skill transfer on the ant pair from the committed pretrainings",
    "HAT and MCP transferred from their committed standard-scale pretrainings on AntContinuousGoal (goals in "
    "front) to TransAntContinuousGoal (goals behind), HAT also with its source gating kept, beside Scratch; "
    "2 seeds of the transfer from one pretraining each. Paper (at 1M steps): HAT learns fastest and ends highest.",
    _demo_arms, DEMO_METHODS, section="comparison")
"""The demo as an experiment; the report renders it as the comparison."""


DEMO_SETTINGS = "standard-v1"
"""The version of the standard scale the demo runs (:data:`~hatrl.experiments.scales.STANDARD_VERSIONS`): the one the
committed pretrainings were made at (an import must equal its pretraining job's config), whatever version
``standard`` names."""


def demo_scale(steps: int | None = None, full: bool = False) -> Scale:
    """The demo's scale: the standard scale's PPO, networks and pretraining on the ant pair, ``steps`` transfer
    steps (default :data:`DEMO_TRANSFER_STEPS`), :data:`DEMO_SEEDS` seeds from the pretraining of seed 0; the
    committed pretrainings unless ``full``."""
    t = DEMO_TRANSFER_STEPS if steps is None else steps
    std = SCALES[DEMO_SETTINGS]
    if t < std.n_steps * std.n_envs:
        raise ConfigError(f"--steps must be at least one PPO rollout ({std.n_steps * std.n_envs}), got {t}")
    pretrained = {} if full else {k: str(PRETRAINED_DIR / v) for k, v in DEMO_PRETRAINED.items()}
    return replace(std, name="demo", seeds=DEMO_SEEDS, transfer_steps=t, comparison_pairs=(ANT_PAIR,),
                   eval_episodes=DEMO_EVAL_EPISODES, pretrained=pretrained, pretrain_seed=0)


def check_pretrained(scale: Scale) -> None:
    """One clear error when a committed pretraining the demo needs is not here (an installed package without the
    repository, or a clone that lost the files)."""
    missing = [p for p in scale.pretrained.values() if not (Path(p) / "checkpoint.pt").exists()]
    if missing:
        raise ConfigError(f"the demo's pretrained runs are missing ({', '.join(missing)}): they are committed "
                          "under pretrained/ in the repository, so run the demo from a clone of it; or pretrain "
                          "them too with `hatrl demo --full`")


def check_out(out: Path) -> None:
    """One clear error when ``out`` holds the results of the demo before it ran as an experiment of its own
    (``experiments/comparison.json`` at scale ``demo``): its report would show both, the old one on other budgets."""
    import json

    old = Path(out) / "experiments" / "comparison.json"
    try:
        name = json.loads(old.read_text())["scale"]["name"]
    except (OSError, ValueError, KeyError, TypeError):
        return
    if name == "demo":
        raise ConfigError(f"{out} holds the results of an earlier version of the demo ({old}): give a new --out, "
                          "or delete that directory")


def run_demo(out: Path, steps: int | None = None, quiet: bool = False, full: bool = False,
             clips: bool = True) -> int:
    """Run (or resume) the demo sweep into ``out``, write its report (with a clip of every arm unless not
    ``clips``); print where it is. Returns the exit status."""
    from hatrl.analysis.report import write_report
    from hatrl.experiments.suite import run_experiments

    scale = demo_scale(steps, full=full)
    check_pretrained(scale)
    check_out(out)
    if clips:  # before the sweep, not after ten minutes of it
        from hatrl.video import check_writer_installed

        check_writer_installed()
    src = "pretraining HAT and MCP 2M steps each" if full else f"from {PRETRAINED_DIR}/ant/{{hat,mcp}}"
    print(f"demo: {', '.join(DEMO_METHODS)} on {ANT_PAIR[0]} -> {ANT_PAIR[1]}, {src}; transfer "
          f"{scale.transfer_steps:,} env steps, {scale.seeds} seeds, 2 workers -> {out}", file=sys.stderr)
    res = run_experiments([DEMO_EXPERIMENT], scale, out, workers=2, quiet=quiet, report=False)
    assert res is not None
    if res.interrupted:
        return 1
    from hatrl.video import RenderError

    render_error = None
    try:
        report = write_report(out, clips=clips,
                              log=None if quiet else lambda m: print(f"demo: {m}", file=sys.stderr))
    except RenderError as e:  # the report is written without its clips; the goals table is still the demo's end
        render_error, report = e, out / "report.md"
    table = skill_table(out)
    if table:
        print(table)
    print(f"demo: report {report}\ndemo: figures {report.parent / 'figures'}")
    if render_error is not None:
        raise render_error
    return 0 if res.ok else 1


def skill_table(out: Path) -> str | None:
    """The deterministic evaluation of the demo's final policies (return, task reward, goals reached; mean and
    95% bootstrap CI across seeds), as the report has it: what the demo prints at its end."""
    from hatrl.analysis.report import eval_table
    from hatrl.analysis.results import load_results

    exps = [e for e in load_results(out) if e.name == DEMO_EXPERIMENT.name]
    return eval_table(exps[0].series) if exps else None
