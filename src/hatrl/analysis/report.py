"""``hatrl report DIR``: ``DIR/report.md`` with the figures inline, a table of final returns per task and method, and
the paper's claims as a checklist evaluated from the data. Reads result files only (never trains); with ``--clips``, it
also renders each arm's best and median seed (:mod:`hatrl.analysis.clips`).

Each experiment has one function below that turns its series into figures, table rows and claims, so what is claimed for
an experiment sits next to how it is measured (the tables: :mod:`hatrl.analysis.tables`). A claim names its series by
the paper method's key (:data:`hatrl.paper.PAPER_METHODS`, :data:`~hatrl.paper.ABLATION_VARIANTS`), never by a legend
label; a key no method has is an error, and a claim whose series the results lack is listed as **not run**.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hatrl.analysis import figures as fg
from hatrl.analysis.claims import HEADER, LEVEL, MARK, MIN_SEEDS, NOT_RUN, Arm, Claim, Verdict, greater, insensitive
from hatrl.analysis.clips import CLIP_SIZE, CLIP_STEPS, clips_markdown, kept_clips, plan_clips, render_clips
from hatrl.analysis.results import ExperimentResults, Series, load_results
from hatrl.analysis.stats import Summary
from hatrl.analysis.tables import SHAPING_TERMS as SHAPING_TERMS  # the name the reports' tables cite
from hatrl.analysis.tables import eval_table, eval_values, final_table, skill_panels, steps_text
from hatrl.errors import ConfigError
from hatrl.paper import ABLATION_VARIANTS, PAPER_EXPERIMENTS, PAPER_METHODS, VARIANT_METHODS

KNOWN_METHODS = {m.key: m for m in (*PAPER_METHODS.values(), *ABLATION_VARIANTS, *VARIANT_METHODS.values())}
"""Every key a claim may name."""


@dataclass
class Section:
    """What one experiment contributes to the report."""

    figures: list[tuple[str, Path]] = field(default_factory=list)
    """(caption, PNG path)."""
    tables: list[str] = field(default_factory=list)
    claims: list[Claim] = field(default_factory=list)


def arm(s: Series, values: dict[int, float], name: str | None = None) -> Arm:
    """The claim's view of series ``s``: ``values`` by seed, with the pretraining each seed started from."""
    return Arm.of(name or s.label, values, s.pretrain_ids())


def _result_tables(sec: Section, series: list[Series], x_name: str | None = None,
                   sources: list[Series] = ()) -> None:
    """The final-return table, the deterministic evaluations' table where the arms have them, and the
    evaluations of ``sources``' pretrained policies on their source tasks (what the transfers start from)."""
    tables = [final_table(series, x_name), eval_table(series, x_name)]
    if sources:
        tables.append(eval_table(sources, x_name, kind="evaluate-source"))
    sec.tables += [tb for tb in tables if tb]


def _label(key: str) -> str:
    """The paper's name of method key ``key``; a key no method has is a bug in a claim below, so it raises."""
    if key not in KNOWN_METHODS:
        raise KeyError(f"a report claim names the method key {key!r}, which no method has; the keys are "
                       f"{', '.join(KNOWN_METHODS)} (hatrl.paper)")
    return KNOWN_METHODS[key].label


def _not_run(exp: ExperimentResults, text: str, keys: list[str]) -> Claim:
    what = " and ".join(f"{_label(k)} (`{k}`)" for k in keys)
    return Claim(exp.name, text, Verdict(NOT_RUN, f"no {what} series in these results: `{exp.name}` ran "
                                                  "without it"))


def _task_claim(exp: ExperimentResults, sec: Section, sa: Series, sb: Series, text: str, name_a: str,
                name_b: str, skill_text: str) -> None:
    """The claims "sa > sb" on the task reward of their deterministic evaluations, and on the task's skill
    measure there (:data:`~hatrl.analysis.results.PROGRESS_KEYS`: goals reached, obstacles passed;
    ``skill_text`` with ``{measure}`` for its name), where both have them."""
    if not sa.rollouts.get("evaluate") or not sb.rollouts.get("evaluate"):
        return
    ea, eb = eval_values(sa), eval_values(sb)
    sec.claims.append(Claim(exp.name, text, greater(arm(sa, ea["task reward"], name_a),
                                                    arm(sb, eb["task reward"], name_b))))
    skill = [k for k in ea if k in eb and k not in ("return", "task reward")]
    if skill:
        sec.claims.append(Claim(exp.name, skill_text.format(measure=skill[0]),
                                greater(arm(sa, ea[skill[0]], name_a), arm(sb, eb[skill[0]], name_b))))


def _claims(exp: ExperimentResults, sec: Section, a: tuple[str, Series | None], b: tuple[str, Series | None], text: str,
            names: tuple[str, str] | None = None, task_text: str | None = None, skill_text: str | None = None) -> None:
    """The claim "A > B" on the final return, on the task reward of the deterministic evaluations (``task_text``,
    default ``text`` + "in task reward") and on the task's skill measure there (``skill_text``, with ``{measure}``
    for its name; default ``text`` + "in {measure}"); ``a`` and ``b`` are ``(method key, its series or None)``. A
    series missing: the claim is listed as not run."""
    (key_a, sa), (key_b, sb) = a, b
    name_a, name_b = names or (_label(key_a), _label(key_b))
    if sa is None or sb is None:
        sec.claims.append(_not_run(exp, text, [k for k, s in (a, b) if s is None]))
        return
    sec.claims.append(Claim(exp.name, text, greater(arm(sa, sa.final_values(), name_a),
                                                    arm(sb, sb.final_values(), name_b))))
    _task_claim(exp, sec, sa, sb, task_text or f"{text} in task reward (deterministic evaluation)", name_a, name_b,
                skill_text or f"{text} in {{measure}} (deterministic evaluation)")


def _vs(exp: ExperimentResults, sec: Section, panel: str | None, key_a: str, key_b: str, text: str,
        x: float | None = None) -> None:
    """:func:`_claims` for the series of method keys ``key_a`` and ``key_b`` in ``panel`` (at ``x``)."""
    _claims(exp, sec, (key_a, exp.find(panel, _check(key_a), x)), (key_b, exp.find(panel, _check(key_b), x)), text)


def _check(key: str) -> str:
    _label(key)
    return key


def _fig(sec: Section, caption: str, paths: list[Path]) -> None:
    sec.figures.append((caption, paths[0]))


def _panels(exp: ExperimentResults) -> list[tuple[str, list[Series]]]:
    return [(p, [s for s in exp.series if s.panel == p]) for p in exp.panels()]


def _pretraining_panels(exp: ExperimentResults) -> list[tuple[str, list[Series]]]:
    """One panel per source task, one series per distinct pretraining (Scratch has none)."""
    out: dict[str, dict[str, Series]] = {}
    for s in exp.series:
        src = s.spec.get("source")
        if src and s.pretrain:
            out.setdefault(src, {}).setdefault(str(s.spec.get("pretrain_method")), s)
    return [(src, list(d.values())) for src, d in out.items()]


# ------------------------------------------------------------------------------------------------ experiments

def comparison(exp: ExperimentResults, fig_dir: Path) -> Section:
    sec = Section()
    panels = _panels(exp)
    _fig(sec, "Learning curves on the target tasks (min-max band over seeds, as the paper)",
         fg.plot_curves(panels, fig_dir / "comparison_curves", band="minmax"))
    _fig(sec, "The same curves with the 95% bootstrap CI of the mean",
         fg.plot_curves(panels, fig_dir / "comparison_curves_ci", band="ci"))
    if any(r.skills is not None for _, ss in panels for s in ss for r in s.runs.values()):
        _fig(sec, "The skill during training (the training policy's, at its episodes' ends; min-max band over the "
             "seeds that logged it)", fg.plot_curves(panels, fig_dir / "comparison_skill_curves", measure="skill"))
    pre = _pretraining_panels(exp)
    if pre:
        _fig(sec, "Pretraining on the source tasks (what each transfer starts from)",
             fg.plot_curves(pre, fig_dir / "comparison_pretraining", runs="pretrain"))
    skill = skill_panels(panels)
    if any(arms for _, _, arms in skill):
        _fig(sec, "The skill reached on the target tasks, beside what each pretraining reached on its source task",
             fg.plot_skill(skill, fig_dir / "comparison_skill"))
    _result_tables(sec, exp.series, sources=[s for _, ss in pre for s in ss])
    for panel, series in panels:
        hat = exp.find(panel, "hat")
        for s in series:
            if s.method != "hat" and s.method in PAPER_METHODS:  # a variant of ours is shown, not a paper claim
                _vs(exp, sec, panel, "hat", s.method, f"HAT > {s.label} on {panel}")
                if hat is not None:  # the paper's "learns fastest": the area under the curve, not its end
                    sec.claims.append(Claim(exp.name, f"HAT learns faster than {s.label} on {panel} (mean return "
                                            "over the run)", greater(arm(hat, hat.learning_values(), "HAT"),
                                                                     arm(s, s.learning_values()))))
    return sec


def transfer_range(exp: ExperimentResults, fig_dir: Path) -> Section:
    sec = Section()
    arcs = {s.x: s.panel for s in exp.series if s.x is not None}
    _fig(sec, "Final return vs transfer arc (farther from the pretraining arc to the right)",
         fg.plot_final_vs_x(exp.series, fig_dir / "transfer_range", "transfer task",
                            "Transfer range (return at the budget)",
                            xticks={x: f"arc {int(x)}" for x in sorted(arcs)}))
    _fig(sec, "Learning curves per arc", fg.plot_curves(_panels(exp), fig_dir / "transfer_range_curves"))
    _result_tables(sec, exp.series, sources=[s for _, ss in _pretraining_panels(exp) for s in ss])
    if not arcs:
        return sec
    lo, hi = int(min(arcs)), int(max(arcs))
    near, far = arcs[min(arcs)], arcs[max(arcs)]
    _vs(exp, sec, far, "finetune", "mcp", f"MCP falls below Finetune on arc {hi} ({far})")
    for x in sorted(arcs):
        _vs(exp, sec, arcs[x], "hat", "mcp", f"HAT > MCP on arc {int(x)} ({arcs[x]})")
    # "HAT stays on top across the range": HAT against every other method on the farthest arc (MCP is compared
    # on every arc above)
    for s in exp.series:
        if s.panel == far and s.method not in ("hat", "mcp"):
            _vs(exp, sec, far, "hat", s.method, f"HAT > {s.label} on arc {hi} ({far})")
    if far != near:
        _claims(exp, sec, ("mcp", exp.find(near, "mcp")), ("mcp", exp.find(far, "mcp")),
                f"MCP's return falls from arc {lo} to arc {hi}", names=(f"MCP {near}", f"MCP {far}"),
                task_text=f"MCP's task reward falls from arc {lo} to arc {hi} (deterministic evaluation)",
                skill_text=f"MCP's {{measure}} falls from arc {lo} to arc {hi} (deterministic evaluation)")
    return sec


def period(exp: ExperimentResults, fig_dir: Path) -> Section:
    sec = Section()
    panels = _panels(exp)
    _fig(sec, "Final return normalized by the best P of each task",
         fg.plot_period(panels, fig_dir / "period"))
    _fig(sec, "Learning curves per P", fg.plot_curves(panels, fig_dir / "period_curves"))
    _result_tables(sec, exp.series, x_name="P")
    for panel, series in panels:
        by_p = {s.x: arm(s, s.final_values()) for s in series if s.x is not None}
        sec.claims.append(Claim(exp.name, f"performance is insensitive to P on {panel}", insensitive(by_p)))
    return sec


def ablation(exp: ExperimentResults, fig_dir: Path) -> Section:
    sec = Section()
    curves = [(p, ss) for p, ss in _panels(exp) if any(s.spec.get("target") for s in ss)]
    rw = [s for s in exp.series if s.spec.get("target") is None]
    if curves:
        _fig(sec, "HAT transfer after pretraining with and without DR / UR",
             fg.plot_curves(curves, fig_dir / "ablation_curves"))
        _fig(sec, "The same with the 95% bootstrap CI", fg.plot_curves(curves, fig_dir / "ablation_curves_ci",
                                                                        band="ci"))
        transfers = [s for _, ss in curves for s in ss]
        _result_tables(sec, transfers, sources=transfers)  # each variant's own pretraining on the source task
        for panel, ss in curves:
            for s in ss:
                if s.method != "hat":
                    _vs(exp, sec, panel, "hat", s.method, f"HAT > {s.label} on {panel}")
    if rw:
        _fig(sec, "Pretrained primitives under random gating weights w ~ U(0,1)^k (one color per w)",
             fg.plot_random_weights(rw, fig_dir / "ablation_random_weights"))
        by_seed = {s.method: {k: r["spread"] for k, r in s.rollouts.get("random-weights", {}).items()} for s in rw}
        spreads = {k: Summary.of(list(v.values())) for k, v in by_seed.items()}
        arms = {s.method: arm(s, by_seed[s.method], _label(s.method)) for s in rw}
        rows = ["| pretraining | spread of final xy (m): mean | 95% CI | seeds |", "|---|---:|---|---:|"]
        rows += [f"| {s.label} | {v.mean:.2f} | [{v.ci_lo:.2f}, {v.ci_hi:.2f}] | {v.n} |"
                 for s, v in ((s, spreads[s.method]) for s in rw)]
        sec.tables.append("\n".join(rows))
        for other in ("hat-no-dr", "hat-no-dr-ur"):
            text = f"DR diversifies the primitives: random-w spread HAT > {_label(other)}"
            missing = [k for k in ("hat", other) if k not in spreads]
            sec.claims.append(_not_run(exp, text, missing) if missing else Claim(
                exp.name, text, greater(arms["hat"], arms[other])))
    return sec


def primitive_quality(exp: ExperimentResults, fig_dir: Path) -> Section:
    sec = Section()
    _fig(sec, "Transfer return vs the pretraining steps of the primitives it starts from",
         fg.plot_final_vs_x(exp.series, fig_dir / "primitive_quality", "pretraining env steps",
                            "Transfer from primitives of increasing quality", logx=True))
    stages = sorted({s.x for s in exp.series if s.x is not None})
    pre = [s for s in exp.series if s.pretrain]
    if pre:
        last = [s for s in pre if s.x == stages[-1]]
        _fig(sec, "The staged pretraining runs (one run, checkpoints at each stage)",
             fg.plot_curves([("pretraining", last)], fig_dir / "primitive_quality_pretraining", runs="pretrain"))
    _result_tables(sec, exp.series, x_name="pretrain steps", sources=exp.series)  # each stage: the x axis's quality
    for x, which in ((stages[0], "least"), (stages[-1], "most")) if stages else ():
        _vs(exp, sec, None, "hat", "mcp", f"HAT > MCP from the {which}-trained primitives ({steps_text(x)})", x=x)
    return sec


def trajectories(exp: ExperimentResults, fig_dir: Path) -> Section:
    sec = Section()
    _fig(sec, "Torso xy toward the fixed goal (star) at points of the transfer; first seed bold",
         fg.plot_goal_trajectories(exp.series, fig_dir / "trajectories"))
    rows = ["| method | transfer steps | min distance to goal (m): mean | 95% CI | reached | seeds |",
            "|---|---:|---:|---|---:|---:|"]
    dist: dict[tuple[str, float | None], Arm] = {}
    for s in exp.series:
        ro = s.rollouts.get("goal", {})
        d = Summary.of([r["min_distance_mean"] for r in ro.values()])
        dist[(s.method, s.x)] = arm(s, {k: r["min_distance_mean"] for k, r in ro.items()})
        reached = np.mean([r["reached_fraction"] for r in ro.values()]) if ro else float("nan")
        rows.append(f"| {s.label} | {steps_text(s.x)} | {d.mean:.2f} | [{d.ci_lo:.2f}, {d.ci_hi:.2f}] | "
                    f"{reached:.0%} | {d.n}/{s.planned} |")
    sec.tables.append("\n".join(rows))
    xs = sorted({s.x for s in exp.series if s.x is not None})
    if xs:
        text = f"HAT gets nearer the arc-3 goal than MCP after {steps_text(xs[-1])} transfer steps (min distance)"
        missing = [k for k in ("hat", "mcp") if (k, xs[-1]) not in dist]
        sec.claims.append(_not_run(exp, text, missing) if missing else Claim(
            exp.name, text, greater(dist[("hat", xs[-1])], dist[("mcp", xs[-1])], higher_is_better=False)))
    return sec


SECTIONS: dict[str, Callable[[ExperimentResults, Path], Section]] = {
    "comparison": comparison, "transfer-range": transfer_range, "period": period, "ablation": ablation,
    "primitive-quality": primitive_quality, "trajectories": trajectories,
}


def _sweep_status(out: Path) -> str:
    try:
        st = json.loads((out / "sweep" / "status.json").read_text())
    except (OSError, json.JSONDecodeError):
        return ""
    return (f"Last sweep ({st.get('sweep')}, {st.get('time')}): {st.get('done')}/{st.get('total')} jobs done, "
            f"{len(st.get('failed', {}))} failed, {st.get('blocked', 0)} blocked, {st.get('pending', 0)} pending.")


def versions_text(exps: list[ExperimentResults]) -> str:
    """Which package versions made the finished runs (transfers and pretrainings): one set, or each set with its
    count when they differ, and how many runs recorded none (made before hatrl recorded them)."""
    runs = {r.id: r for e in exps for s in e.series for r in (*s.runs.values(), *s.pretrain.values())}
    if not runs:
        return ""
    counts: dict[tuple, int] = {}
    for r in runs.values():
        for v in r.versions:
            counts[v] = counts.get(v, 0) + 1
    unknown = sum(not r.versions for r in runs.values())

    def fmt(v: tuple) -> str:
        return ", ".join(f"{k} {ver}" for k, ver in v)

    if len(counts) == 1 and not unknown:
        return f"Every run ({len(runs)}) was made with {fmt(next(iter(counts)))}."
    lines = [f"**The runs were made with different versions** ({len(runs)} runs; a run resumed under other "
             "versions counts under each):" if len(counts) > 1 else f"Versions of the {len(runs)} runs:", ""]
    lines += [f"- {n} runs: {fmt(v)}" for v, n in sorted(counts.items(), key=lambda kv: -kv[1])]
    if unknown:
        lines.append(f"- {unknown} runs recorded no versions (made before hatrl recorded them in config.json)")
    return "\n".join(lines)


def write_report(out: str | Path, *, clips: bool = False, clip_steps: int = CLIP_STEPS,
                 clip_size: tuple[int, int] = CLIP_SIZE, log: Callable[[str], None] | None = None) -> Path:
    """Write ``out/report.md`` (and ``out/figures/``) from the results in ``out``; returns the report's path.

    ``clips``: render, and show, each arm's best and median seed (by its progress measure where every seed's
    deterministic evaluation has one, else by its final return) as a GIF of ``clip_steps`` steps at
    ``clip_size`` (width, height) in ``out/clips/``, in its experiment's section (:mod:`hatrl.analysis.clips`;
    ``log`` hears of each clip). Rendering takes seconds per clip on a CPU: the report is written first without
    them, so an interrupted or failed rendering loses nothing else, and rewritten once they are done. When
    MuJoCo cannot render, the rewritten report says so in each clips section, and :class:`~hatrl.video.RenderError`
    is raised after it is written. Without ``clips`` the clips already rendered are shown as they are
    (:func:`~hatrl.analysis.clips.kept_clips`)."""
    out = Path(out)
    if not (out / "experiments").is_dir():
        raise ConfigError(f"{out} holds no experiment results (no {out / 'experiments'}); run "
                          "`hatrl experiment NAME --out DIR` first")
    if clips and (clip_steps < 1 or min(clip_size) < 16):
        raise ConfigError(f"clips need at least 1 step and 16x16 pixels, got {clip_steps} steps at "
                          f"{clip_size[0]}x{clip_size[1]}")
    if clips:
        from hatrl.video import check_writer_installed

        check_writer_installed()
    exps = load_results(out)
    fig_dir = out / "figures"
    unknown = [f"{e.name} (section {e.section!r})" for e in exps if e.section not in SECTIONS]
    if unknown:
        raise ConfigError(f"{out / 'experiments'} holds manifests of experiments with no report section: "
                          f"{', '.join(unknown)}; the sections are {', '.join(SECTIONS)}: remove them, or plan "
                          "them with Experiment(section=...)")
    sections = [(e, SECTIONS[e.section](e, fig_dir)) for e in exps]
    from hatrl.runs import atomic_write_text

    stamp = time.strftime("%Y-%m-%d %H:%M")
    path = out / "report.md"
    atomic_write_text(path, _markdown(out, stamp, sections))
    planned = {e.name: plan_clips(e) for e in exps}
    if not clips:  # the clips already rendered, as they are: a report rebuilt from a clone keeps them
        kept = {name: kept_clips(out, cs) for name, cs in planned.items()}
        if any(steps is not None for steps in kept.values()):
            atomic_write_text(path, _markdown(out, stamp, sections, {
                name: clips_markdown(cs, steps) for name, cs in planned.items()
                if (steps := kept[name]) is not None}))
        return path
    error = render_clips(out, [c for cs in planned.values() for c in cs], clip_steps, clip_size, log)
    atomic_write_text(path, _markdown(out, stamp, sections,
                                {name: clips_markdown(cs, clip_steps, error) for name, cs in planned.items()}))
    if error is not None:
        from hatrl.video import RenderError

        raise RenderError(f"{error}. {path} is written, without the clips")
    return path


VERDICT_RULE = (
    f"Judged by a test on the difference between the arms across seeds (`hatrl.analysis.claims`): holds = the "
    f"two-sided {LEVEL:.0%} CI of A − B lies on the claimed side of 0 (Welch's t; the paired t where the arms' "
    f"seeds share their pretrainings), reversed = on the other side, inconclusive = it covers 0. On equal arms "
    f"each wrong verdict has probability at most {(1 - LEVEL) / 2:.1%} (simulated: "
    "`benchmarks/results/verdicts.md`). No verdict (insufficient data) for an arm with fewer than "
    f"{MIN_SEEDS} seeds or whose seeds share a pretraining. Beside it rliable's view: IQM across seeds "
    "[stratified-bootstrap 95% CI] and the probability that a seed of A beats a seed of B. For an inconclusive "
    "claim, the seeds per arm that would separate the observed difference with 80% power (normal arms with the "
    "observed spreads; up to the paper's 10).")


def _absent_experiments(exps: list[ExperimentResults]) -> list[Claim]:
    """The claim of each of the paper's experiments (:data:`~hatrl.paper.PAPER_EXPERIMENTS`) this directory holds no
    results of, and of each target task an experiment's claim names that its results lack, as not run, with the
    command that runs it at the directory's scale: the checklist lists every claim of the paper. Only for a
    directory of the paper's experiments (the demo's, an experiment of its own name, gets none)."""
    have = {e.name: e for e in exps}
    if not exps or any(name not in PAPER_EXPERIMENTS for name in have):
        return []  # (a directory of other experiments, as the demo's: no paper reproduction to check off)
    scale = next((e.scale.get("name") for e in exps if e.scale.get("name")), "standard")
    out = []
    for pe in PAPER_EXPERIMENTS.values():
        run = f"`hatrl experiment {pe.name} --scale {scale} --out DIR`"
        if pe.name not in have:
            out.append(Claim(pe.name, f"{pe.claim} ({pe.figure}, `{pe.name}`)",
                             Verdict(NOT_RUN, f"no `{pe.name}` results in this directory: {run} runs it")))
            continue
        panels = {s.panel for s in have[pe.name].series}
        out += [Claim(pe.name, f"{pe.claim}: {task} ({pe.figure}, `{pe.name}`)",
                      Verdict(NOT_RUN, f"no {task} arm in these results: {run[:-1]} --tasks {task}` runs it"))
                for task in pe.targets if task not in panels]
    return out


def _markdown(out: Path, stamp: str, sections: list[tuple[ExperimentResults, Section]],
              clips: dict[str, str] | None = None) -> str:
    """The report's text; ``clips``: each experiment's clips subsection, by name (none: no clips)."""
    exps = [e for e, _ in sections]
    claims = [c for _, s in sections for c in s.claims] + _absent_experiments(exps)
    lines = [f"# hatrl results: `{out.name}`", "",
             f"Written by `hatrl report` on {stamp} from the result files in this "
             "directory. Final return = mean episode return over the last 10% of a run's env steps; statistics "
             "across seeds: mean, IQM (interquartile mean) and 95% percentile-bootstrap CI of the mean. Only "
             "finished runs count.", ""]
    for name, purpose in dict.fromkeys((e.scale.get("name", "?"), e.scale.get("purpose")) for e in exps):
        if purpose:  # a scale that answers no question of the paper says so above every number
            lines += [f"> **What this report is:** the `{name}` scale, {purpose}.", ""]
    for text in (_sweep_status(out), versions_text(exps)):
        if text:
            lines += [text, ""]
    lines += ["## Scales", "", "| experiment | figure | scale | seeds | pretraining | transfer |",
              "|---|---|---|---:|---:|---:|"]
    for e in exps:
        sc = e.scale
        lines.append(f"| {e.name} | {e.figure} | {sc.get('name', '?')} | {sc.get('seeds', '?')} | "
                     f"{steps_text(sc.get('pretrain_steps'))} | {steps_text(sc.get('transfer_steps'))} |")
    lines += ["", "## The paper's claims", "", VERDICT_RULE, "", HEADER]
    lines += [c.markdown() for c in claims] or ["| – | no claims could be evaluated yet | |"]
    counts = {k: sum(c.verdict.status == k for c in claims) for k in MARK}
    lines += ["", ", ".join(f"{v} {k}" for k, v in counts.items()), ""]
    for e, s in sections:
        lines += [f"## {e.title} ({e.figure}, `{e.name}`)", "", e.description, ""]
        for caption, png in s.figures:
            lines += [f"![{caption}]({png.relative_to(out).as_posix()})", "", f"*{caption}*", ""]
        for t in s.tables:
            lines += [t, ""]
        if clips and clips.get(e.name):
            lines += [clips[e.name], ""]
    return "\n".join(lines)
