"""The report's figures (matplotlib, PNG and PDF), made from loaded results (:mod:`hatrl.analysis.results`) only.

Learning curves are drawn as in the paper: each seed's curve smoothed by an exponential moving average, the
mean over seeds as the line and the min-max over seeds as the band; a second version shades the pointwise 95%
bootstrap CI of the mean instead, which is what the claims are judged on.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after choosing the headless backend)
import numpy as np  # noqa: E402

from hatrl.analysis.curves import aligned_curves  # noqa: E402
from hatrl.analysis.results import Series  # noqa: E402
from hatrl.analysis.stats import bootstrap_ci_curves  # noqa: E402

COLORS = {"HAT": "tab:red", "MCP": "tab:blue", "Finetune": "tab:green", "Scratch": "tab:gray",
          "Option-Critic": "tab:purple", "MLSH": "tab:orange"}
"""One color per method across every figure."""


def steps_label(x: float, _pos: object = None) -> str:
    """Env steps as a short tick label: 0, 50k, 1.5M."""
    if abs(x) >= 1e6:
        return f"{x / 1e6:g}M"
    if abs(x) >= 1e3:
        return f"{x / 1e3:g}k"
    return f"{x:g}"


def color(label: str, i: int) -> str:
    """The method's color for the paper's method names; the ``i``-th of the cycle for variants (``HAT P=5``)."""
    return COLORS.get(label, f"C{i % 10}")


def save(fig: plt.Figure, out_base: Path) -> list[Path]:
    """Save ``fig`` as ``out_base.png`` and ``out_base.pdf``; close it."""
    out_base.parent.mkdir(parents=True, exist_ok=True)
    paths = [out_base.with_suffix(".png"), out_base.with_suffix(".pdf")]
    fig.tight_layout()
    for p in paths:
        fig.savefig(p, dpi=120)
    plt.close(fig)
    return paths


def _grid(n: int, width: float = 5.0, height: float = 3.8) -> tuple[plt.Figure, np.ndarray]:
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(width * cols, height * rows), squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return fig, axes


def plot_curves(panels: Sequence[tuple[str, Sequence[Series]]], out_base: Path, band: str = "minmax",
                smoothing: float = 0.1, runs: str = "runs", measure: str = "return") -> list[Path]:
    """One axes per panel, one line per series: mean over seeds of the EMA-smoothed return, with the min-max
    band (``band="minmax"``) or the 95% bootstrap CI of the mean (``band="ci"``). ``runs="pretrain"`` plots the
    series' pretraining runs instead. ``measure="skill"``: the training policy's skill at its episodes' ends
    (:attr:`~hatrl.analysis.results.Run.skills`) instead of the return, from the runs that logged it. Panels
    without a finished run are left out (the tables list them as 0/n); with none anywhere, the first panel is
    drawn empty."""
    if measure not in ("return", "skill"):
        raise ValueError(f"measure must be 'return' or 'skill', got {measure!r}")

    def curves(s: Series) -> list:
        rs = list(getattr(s, runs).values())
        return [(r.env_steps, r.returns) for r in rs] if measure == "return" else \
            [(r.env_steps, r.skills) for r in rs if r.skills is not None]

    panels = [(t, ss) for t, ss in panels if any(curves(s) for s in ss)] or list(panels[:1])
    fig, axes = _grid(len(panels))
    for ax, (title, series) in zip(axes.flat, panels, strict=False):
        for i, s in enumerate(series):
            rs = curves(s)
            if not rs:
                continue
            grid, y = aligned_curves(rs, smoothing)
            if grid.size == 0:
                continue
            c = color(s.label, i)
            ax.plot(grid, y.mean(0), color=c, label=f"{s.label} (n={len(rs)})")
            lo, hi = (y.min(0), y.max(0)) if band == "minmax" else bootstrap_ci_curves(y)
            ax.fill_between(grid, lo, hi, color=c, alpha=0.2, linewidth=0)
        ax.set_title(title)
        ax.set_xlabel("environment steps")
        ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(steps_label))
        ax.set_ylabel("episode return" if measure == "return" else "skill at episode end (training policy)")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    fig.suptitle(f"EMA-smoothed {'return' if measure == 'return' else 'skill'}: mean over seeds, " +
                 ("min-max band" if band == "minmax" else "95% bootstrap CI of the mean"), fontsize=10)
    return save(fig, out_base)


@dataclass(frozen=True)
class SkillArm:
    """One arm of :func:`plot_skill`: its label and, per seed, its skill measure after the transfer and that of
    the pretrained policy it started from on the source task (empty: no pretraining, as Scratch)."""

    label: str
    target: tuple[float, ...]
    source: tuple[float, ...] = ()


def plot_skill(panels: Sequence[tuple[str, str, Sequence[SkillArm]]], out_base: Path) -> list[Path]:
    """One axes per ``(title, measure label, arms)`` panel: each arm's skill measure on the target task (one
    filled dot per seed, the mean and its 95% bootstrap CI as a bar), beside the skill of its pretrained policies
    on the source task (open dots, mean as a tick), so the return curves' reader sees what was transferred and
    what was reached. Panels without an arm with a value are left out; with none anywhere, an empty axes says so."""
    from hatrl.analysis.stats import Summary

    panels = [(t, m, [a for a in arms if a.target]) for t, m, arms in panels]
    panels = [p for p in panels if p[2]] or [("no deterministic evaluations yet", "", [])]
    fig, axes = _grid(len(panels), width=max(5.0, 1.0 + 0.9 * max(len(p[2]) for p in panels)))
    rng = np.random.default_rng(0)  # the dots' jitter only: the same figure for the same results
    for ax, (title, measure, arms) in zip(axes.flat, panels, strict=False):
        for i, a in enumerate(arms):
            c = color(a.label, i)
            t = Summary.of(a.target)
            ax.bar(i + 0.12, t.mean, width=0.36, color=c, alpha=0.35)
            if t.n > 1:
                ax.errorbar(i + 0.12, t.mean, yerr=[[t.mean - t.ci_lo], [t.ci_hi - t.mean]], color=c,
                            capsize=4, linewidth=1.5)
            ax.plot(i + 0.12 + rng.uniform(-0.08, 0.08, t.n), t.values, "o", color=c, markersize=5)
            if a.source:
                s = Summary.of(a.source)
                ax.plot(i - 0.22 + rng.uniform(-0.05, 0.05, s.n), s.values, "o", mfc="none", color=c,
                        markersize=5)
                ax.plot([i - 0.32, i - 0.12], [s.mean, s.mean], color=c, linewidth=1.5)
        ax.set_xticks(range(len(arms)), [a.label for a in arms], rotation=20, ha="right", fontsize=8)
        ax.set_title(title)
        ax.set_ylabel(f"{measure} per episode" if measure else "")
        ax.set_ylim(bottom=min(0.0, *(v for a in arms for v in (*a.target, *a.source))))
        ax.grid(alpha=0.3, axis="y")
        if not arms:
            ax.text(0.5, 0.5, "no deterministic evaluations yet", transform=ax.transAxes, ha="center")
    fig.suptitle("Deterministic evaluation: after the transfer on the target task (filled: seeds; bar: mean, 95% "
                 "CI)\nand the pretrained policy on its source task (open: seeds; tick: mean)", fontsize=9)
    return save(fig, out_base)


def plot_final_vs_x(series: Sequence[Series], out_base: Path, xlabel: str, title: str,
                    xticks: dict[float, str] | None = None, logx: bool = False) -> list[Path]:
    """Final return (mean and 95% CI over seeds) against each series' ``x``, one line per label."""
    fig, ax = plt.subplots(figsize=(6, 4))
    labels = list(dict.fromkeys(s.label for s in series))
    for i, label in enumerate(labels):
        pts = sorted((s.x, s.finals()) for s in series if s.label == label and s.x is not None and s.runs)
        if not pts:
            continue
        x = np.array([p[0] for p in pts])
        m = np.array([p[1].mean for p in pts])
        err = np.array([[p[1].mean - p[1].ci_lo for p in pts], [p[1].ci_hi - p[1].mean for p in pts]])
        ax.errorbar(x, m, yerr=err, color=color(label, i), marker="o", capsize=4, label=label)
    if xticks:
        ax.set_xticks(list(xticks), list(xticks.values()))
    if logx:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("final return (mean, 95% CI)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    return save(fig, out_base)


def normalized_by_best(series: Sequence[Series]) -> dict[float, np.ndarray]:
    """Per-seed final returns of each series (by ``x``) divided by the best series' mean final return."""
    means = {s.x: s.finals().mean for s in series if s.runs and s.x is not None}
    if not means:
        return {}
    best = max(means.values())
    scale = best if best > 0 else 1.0
    return {s.x: np.array(s.finals().values) / scale for s in series if s.runs and s.x is not None}


def plot_period(panels: Sequence[tuple[str, Sequence[Series]]], out_base: Path) -> list[Path]:
    """Normalized final return (by the best P of each task; mean and 95% CI over seeds) against P."""
    from hatrl.analysis.stats import Summary

    fig, ax = plt.subplots(figsize=(6, 4))
    for i, (task, series) in enumerate(panels):
        norm = normalized_by_best(series)
        if not norm:
            continue
        xs = sorted(norm)
        sums = [Summary.of(norm[x]) for x in xs]
        m = np.array([s.mean for s in sums])
        err = np.array([[s.mean - s.ci_lo for s in sums], [s.ci_hi - s.mean for s in sums]])
        unit = "gradient steps" if "gradient steps" in task else "PPO updates"
        label = task if unit in task else f"{task}, P in {unit}"
        ax.errorbar(xs, m, yerr=err, marker="o", capsize=4, color=f"C{i}", label=label)
    ax.set_xscale("log")
    ax.set_xlabel("alternation period P (per phase; its unit in the legend)")
    ax.set_ylabel("final return / best P's (mean, 95% CI)")
    ax.set_title("HAT: sensitivity to the period P")
    ax.axhline(1.0, color="k", linewidth=0.8, alpha=0.5)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    return save(fig, out_base)


def plot_random_weights(series: Sequence[Series], out_base: Path) -> list[Path]:
    """Per series, the torso xy paths of its pretrained primitives under random gating weights (first seed)."""
    have = [s for s in series if s.rollouts.get("random-weights")]
    fig, axes = _grid(max(1, len(have)), width=4.2, height=4.0)
    for ax, s in zip(axes.flat, have, strict=False):
        seed = min(s.rollouts["random-weights"])
        ro = s.rollouts["random-weights"][seed]
        for j, sample in enumerate(ro["samples"]):
            xy = np.asarray(sample["xy"])
            ax.plot(xy[:, 0], xy[:, 1], color=f"C{j % 10}", linewidth=1.2)
            ax.plot(xy[-1, 0], xy[-1, 1], "o", color=f"C{j % 10}", markersize=3)
        ax.plot(0, 0, "k*", markersize=8)
        ax.set_title(f"{s.label} (seed {seed}, spread {ro['spread']:.2f} m)", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.grid(alpha=0.3)
    if not have:
        axes.flat[0].text(0.5, 0.5, "no rollouts yet", ha="center", va="center")
    return save(fig, out_base)


def plot_goal_trajectories(series: Sequence[Series], out_base: Path) -> list[Path]:
    """Rows: methods; columns: points of the transfer (``x`` = env steps); torso xy toward the fixed goal."""
    labels = list(dict.fromkeys(s.label for s in series))
    xs = sorted({s.x for s in series if s.x is not None})
    fig, axes = plt.subplots(max(1, len(labels)), max(1, len(xs)), figsize=(3.4 * max(1, len(xs)),
                             3.4 * max(1, len(labels))), squeeze=False)
    for r, label in enumerate(labels):
        for c, x in enumerate(xs):
            ax = axes[r, c]
            s = next((t for t in series if t.label == label and t.x == x), None)
            ro = s.rollouts.get("goal", {}) if s is not None else {}
            for k, seed in enumerate(sorted(ro)):
                for ep in ro[seed]["episodes"]:
                    xy = np.asarray(ep["xy"])
                    ax.plot(xy[:, 0], xy[:, 1], color=color(label, r), alpha=0.8 if k == 0 else 0.35,
                            linewidth=1.2 if k == 0 else 0.8)
                    ax.plot(*ep["goal"], "k*", markersize=10)
            ax.plot(0, 0, "ko", markersize=4)
            ax.set_title(f"{label} @ {x / 1000:.0f}k steps", fontsize=9)
            ax.set_aspect("equal", adjustable="datalim")
            ax.grid(alpha=0.3)
            if not ro:
                ax.text(0.5, 0.5, "no rollout", transform=ax.transAxes, ha="center", va="center")
    return save(fig, out_base)
