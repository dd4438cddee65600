"""The report's tables, from an experiment's series: final returns across seeds (:func:`final_table`) and the
deterministic evaluations' returns, task reward and progress measure (:func:`eval_table`), with the per-seed values
the claims and the skill figure read (:func:`eval_values`, :func:`skill_panels`). Markdown; reads result files only.
"""

from __future__ import annotations

from hatrl.analysis import figures as fg
from hatrl.analysis.results import PROGRESS_KEYS, Series
from hatrl.analysis.stats import Summary


def steps_text(n: float | None) -> str:
    """An env-step budget in three significant digits (``199k``, ``1M``; ``-`` for none)."""
    if n is None:
        return "-"
    if n >= 999_500:  # three significant digits: 97 updates of 2048 are 198,656 steps, shown "199k"; 999,936 "1M"
        return f"{n / 1e6:.3g}M"
    return f"{n / 1e3:.3g}k" if n >= 1e3 else f"{n:g}"


def final_table(series: list[Series], x_name: str | None = None) -> str:
    """Markdown table of final returns: mean, IQM, 95% bootstrap CI, seeds finished / planned, budget."""
    if x_name is None and any(s.x is not None for s in series):
        x_name = "x"
    xcol = f" {x_name} |" if x_name else ""
    rows = [f"| task |{xcol} method | mean | IQM | 95% CI | seeds | budget |",
            "|---|" + ("---|" if x_name else "") + "---|---:|---:|---|---:|---:|"]
    for s in series:
        f = s.finals()
        xv = (f" {s.x:g} |" if s.x is not None else " – |") if x_name else ""
        if f.n == 0:
            rows.append(f"| {s.panel} |{xv} {s.label} | – | – | – | 0/{s.planned} | {steps_text(s.budget)} |")
        else:
            rows.append(f"| {s.panel} |{xv} {s.label} | {f.mean:.1f} | {f.iqm:.1f} | [{f.ci_lo:.1f}, {f.ci_hi:.1f}] "
                        f"| {f.n}/{s.planned} | {steps_text(s.budget)} |")
    return "\n".join(rows)


SHAPING_TERMS = ("reward_survive", "reward_ctrl", "reward_contact")
"""Reward terms that are not the task: the survival bonus and the control and contact costs. What is left of an
episode's return without them (the ant's progress and reach rewards, the walker's and cheetah's forward or
target-speed reward) is its **task reward**: at quick budgets the survival bonus alone can make a return of
~900 on the ant tasks from a policy that stands still."""


def task_reward(evaluation: dict) -> float:
    """Per-episode sum of a deterministic evaluation's reward terms, without :data:`SHAPING_TERMS`."""
    terms = evaluation.get("reward_terms_mean", {})
    if not terms:
        return float("nan")
    return float(sum(v for k, v in terms.items() if k not in SHAPING_TERMS))


def eval_values(s: Series, kind: str = "evaluate") -> dict[str, dict[int, float]]:
    """By seed, from the arm's ``kind`` rollouts (``evaluate``: its final policy; ``evaluate-source``: its
    pretrained policy on the source task): ``return``, ``task reward`` and the progress measure."""
    evs = s.rollouts.get(kind, {})
    out = {"return": {k: e["return_mean"] for k, e in evs.items()},
           "task reward": {k: task_reward(e) for k, e in evs.items()}}
    for key, label in PROGRESS_KEYS:
        vals = {k: e.get("info_at_end_mean", {}).get(key) for k, e in evs.items()}
        if evs and all(v is not None for v in vals.values()):
            out[label] = vals
            break
    return out


def eval_summaries(s: Series, kind: str = "evaluate") -> dict[str, Summary]:
    """:func:`eval_values` across seeds."""
    return {k: Summary.of(list(v.values())) for k, v in eval_values(s, kind).items()}


def skill_panels(panels: list[tuple[str, list[Series]]]) -> list[tuple[str, str, list[fg.SkillArm]]]:
    """Per panel, its task's skill measure (:data:`~hatrl.analysis.results.PROGRESS_KEYS`, the first one its
    arms' deterministic evaluations have) and, per arm that has it, the per-seed values after the transfer and
    of its pretrained policies on the source task (:func:`hatrl.analysis.figures.plot_skill`'s input)."""
    out = []
    for panel, series in panels:
        evals = [(s, eval_summaries(s), eval_summaries(s, "evaluate-source")) for s in series]
        measures = [k for _, e, _ in evals for k in e if k not in ("return", "task reward")]
        if not measures:
            out.append((panel, "", []))
            continue
        m = measures[0]
        out.append((panel, m, [fg.SkillArm(s.label, e[m].values, src[m].values if m in src else ())
                               for s, e, src in evals if m in e]))
    return out


def eval_table(series: list[Series], x_name: str | None = None, kind: str = "evaluate") -> str | None:
    """Markdown table of the deterministic evaluations (``kind`` rollouts: ``evaluate`` of the final policies,
    ``evaluate-source`` of the pretrained ones on their source tasks); None when there are none."""
    if not any(s.rollouts.get(kind) for s in series):
        return None
    source = kind == "evaluate-source"
    xcol = f" {x_name} |" if x_name else ""
    rows = [f"| {'source task' if source else 'task'} |{xcol} {'pretraining' if source else 'method'} "
            "| return (deterministic) | task reward | progress | progress per seed | seeds |",
            "|---|" + ("---|" if x_name else "") + "---|---|---|---|---|---:|"]
    for s in series:
        e = eval_summaries(s, kind)
        by_seed = next((v for k, v in eval_values(s, kind).items() if k not in ("return", "task reward")), {})
        per_seed = ", ".join(f"s{seed} {by_seed[seed]:.1f}" for seed in sorted(by_seed)) or "–"
        panel, label = (s.spec.get("source"), f"{s.spec.get('pretrain_method')} ({s.label})") if source else \
            (s.panel, s.label)
        xv = (f" {s.x:g} |" if s.x is not None else " – |") if x_name else ""
        prog = next(((k, v) for k, v in e.items() if k not in ("return", "task reward")), None)
        ptxt = f"{prog[0]}: {prog[1].fmt(2)}" if prog else "–"
        n, planned = e["return"].n, (s.pretrainings_planned if source else s.planned)
        if n == 0:
            rows.append(f"| {panel} |{xv} {label} | – | – | – | – | 0/{planned} |")
        else:
            rows.append(f"| {panel} |{xv} {label} | {e['return'].fmt()} | {e['task reward'].fmt()} | {ptxt} "
                        f"| {per_seed} | {n}/{planned} |")
    one = next(e for s in series for e in s.rollouts.get(kind, {}).values())
    what = ("each pretrained policy on its source task, what the transfers start from" if source
            else "each final policy")
    return (f"Deterministic evaluation of {what} (mean action, "
            f"{one.get('episodes', '?')} episodes per seed; mean [95% bootstrap CI] across "
            "seeds, and the progress measure of each seed, `s<seed>`). **Task reward** is the return without the "
            "survival bonus and the control and contact costs "
            # the reports cite the name by the module that writes them (it re-exports it)
            "(`hatrl.analysis.report.SHAPING_TERMS`): what the policy does about the task.\n\n" + "\n".join(rows))
