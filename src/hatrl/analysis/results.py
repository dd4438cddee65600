"""Reading a results directory written by ``hatrl experiment``: manifests, runs, rollouts. Reads files only.

A results directory needs only ``experiments/*.json`` (the manifests), each run's ``config.json`` and
``progress.csv``, and each rollout's ``rollout.json``: checkpoints are not read, so results committed without
them still make the whole report (only its optional clips, :mod:`hatrl.analysis.clips`, render checkpoints).

**Final return** of a run: the mean of ``episode_return_mean`` (itself the mean of the last episodes) over the
rows in the last 10% of the run's env steps. One row is one noisy update; a tenth of the run (~15 updates at
quick scale, ~50 at paper scale) averages the noise without reaching back into the learning phase.

**Mean return over the run** (how fast it learned, the paper's "learns fastest"): the mean of
``episode_return_mean`` over every row, which, rows being updates of equal env steps, is the area under the
learning curve divided by its length; rows before the first episode ended (NaN) are left out.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hatrl.analysis.curves import read_progress
from hatrl.analysis.stats import Summary

FINAL_FRACTION = 0.1
PROGRESS_KEYS = (("goals_reached", "goals reached"), ("obstacles_passed", "obstacles passed"),
                 ("x_position", "x at the end (m)"))
"""A task's skill measure, the first of these its info reports at episode end (the ant's goals; the walker's
slopes, the cheetah's walls or terrace steps passed; else the distance): the report tabulates it from the
deterministic evaluations and claims on it, and ranks seeds by it for the clips."""


@dataclass
class Run:
    """One run directory's learning curve."""

    id: str
    config: dict[str, Any]
    env_steps: np.ndarray
    returns: np.ndarray
    """``episode_return_mean`` per update (NaN before the first episode ended)."""
    versions: tuple[tuple[tuple[str, str], ...], ...] = ()
    """Every set of package versions the run was made with (created, then each resume under other versions),
    as sorted ``(package, version)`` pairs; empty for a run made before hatrl recorded them."""
    skills: np.ndarray | None = None
    """``episode_skill_mean`` per update (the training policy's skill at its last episodes' ends: the ant's goals
    reached, the planar tasks' obstacles passed); None for a run that did not log it (made before hatrl did, or
    on a task that names no skill)."""

    @property
    def budget(self) -> int:
        """Env steps the run was configured for (whole updates)."""
        batch = int(self.config["ppo"]["n_steps"]) * int(self.config.get("n_envs", 1))
        return int(self.config["total_steps"]) // batch * batch

    @property
    def finished(self) -> bool:
        return self.env_steps.size > 0 and self.env_steps[-1] >= self.budget

    def final_return(self, fraction: float = FINAL_FRACTION) -> float:
        if self.env_steps.size == 0:
            return math.nan
        tail = self.returns[self.env_steps >= self.env_steps[-1] * (1 - fraction)]
        tail = tail[~np.isnan(tail)]
        return float(tail.mean()) if tail.size else math.nan

    def mean_return(self) -> float:
        """The mean return over the whole run (the normalized area under its learning curve)."""
        r = self.returns[~np.isnan(self.returns)]
        return float(r.mean()) if r.size else math.nan


def load_run(out: Path, run_id: str) -> Run | None:
    """The run ``run_id`` under ``out``; None when it has no config or no progress row yet."""
    d = out / run_id
    try:
        meta = json.loads((d / "config.json").read_text())
        cfg = meta["config"]
        p = read_progress(d)
    except (OSError, ValueError, KeyError, json.JSONDecodeError):
        return None
    sets = [meta.get("versions")] + [r.get("versions") for r in meta.get("resumed_with", [])]
    skills = p["episode_skill_mean"].astype(float) if "episode_skill_mean" in p else None
    return Run(run_id, cfg, p["env_steps"].astype(float), p["episode_return_mean"].astype(float),
               tuple(tuple(sorted(v.items())) for v in sets if v), skills)


def load_rollout(out: Path, job_id: str) -> dict[str, Any] | None:
    try:
        return json.loads((out / job_id / "rollout.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None


@dataclass
class Series:
    """One arm of an experiment with its finished runs (by seed) and rollouts (by kind, then seed)."""

    experiment: str
    panel: str
    label: str
    """The legend label (display only: the report finds series by ``method`` and ``x``)."""
    method: str
    """The paper method's key (:data:`hatrl.paper.PAPER_METHODS`, or an ablation variant's)."""
    x: float | None
    spec: dict[str, Any]
    planned: int
    """Seeds planned."""
    pretrainings_planned: int = 0
    """Distinct pretrainings the seeds start from (fewer than the seeds when they share one:
    :attr:`~hatrl.experiments.scales.Scale.pretrain_seed`)."""
    runs: dict[int, Run] = field(default_factory=dict)
    pretrain: dict[int, Run] = field(default_factory=dict)
    rollouts: dict[str, dict[int, dict[str, Any]]] = field(default_factory=dict)

    def finals(self) -> Summary:
        """Final return across the finished seeds."""
        return Summary.of(list(self.final_values().values()))

    def final_values(self) -> dict[int, float]:
        """Final return by finished seed."""
        return {seed: r.final_return() for seed, r in self.runs.items()}

    def learning_values(self) -> dict[int, float]:
        """Mean return over the run (:meth:`Run.mean_return`, how fast it learned) by finished seed."""
        return {seed: r.mean_return() for seed, r in self.runs.items()}

    def pretrain_ids(self) -> dict[int, str | None]:
        """By planned seed, the id of the pretraining job its run starts from (None: it has none, e.g. Scratch).
        Seeds of one id share a pretraining (:attr:`~hatrl.experiments.scales.Scale.pretrain_seed`): their spread is
        the transfer's alone."""
        return {int(seed): ids.get("pretrain") for seed, ids in self.spec.get("seeds", {}).items()}

    @property
    def budget(self) -> int | None:
        return next(iter(self.runs.values())).budget if self.runs else None


@dataclass
class ExperimentResults:
    """An experiment's manifest and its series, as read from a results directory (its plan is
    :class:`hatrl.experiments.specs.Experiment`)."""

    name: str
    figure: str
    title: str
    description: str
    scale: dict[str, Any]
    series: list[Series]
    section: str = ""
    """The report section that renders it (the manifest's ``section``; manifests without one: the name)."""

    def panels(self) -> list[str]:
        return list(dict.fromkeys(s.panel for s in self.series))

    def find(self, panel: str | None, method: str, x: float | None = None) -> Series | None:
        """The series of method key ``method`` in ``panel`` (any panel: None) at ``x`` (any: None), if planned."""
        return next((s for s in self.series if s.method == method and panel in (None, s.panel)
                     and x in (None, s.x)), None)


def load_results(out: str | Path) -> list[ExperimentResults]:
    """Every experiment in ``out`` (by its manifest), with finished runs only: a half-done run would bias a
    final return and shorten a curve, so it waits for the sweep."""
    out = Path(out)
    exps = []
    cache: dict[str, Run | None] = {}

    def run(jid: str | None) -> Run | None:
        if jid is None:
            return None
        if jid not in cache:
            r = load_run(out, jid)
            cache[jid] = r if r is not None and r.finished else None
        return cache[jid]

    for f in sorted((out / "experiments").glob("*.json")):
        m = json.loads(f.read_text())
        series = []
        for s in m["series"]:
            pre_ids = {ids.get("pretrain") for ids in s["seeds"].values()} - {None}
            ser = Series(m["experiment"], s["panel"], s["label"], s["method"], s.get("x"), s, planned=len(s["seeds"]),
                         pretrainings_planned=len(pre_ids))
            seen: set[str] = set()  # a rollout shared by seeds (of one pretraining) counts once
            for seed, ids in s["seeds"].items():
                r, p = run(ids["run"]), run(ids.get("pretrain"))
                if r is not None:
                    ser.runs[int(seed)] = r
                if p is not None and all(p is not q for q in ser.pretrain.values()):  # (cached: one object)
                    ser.pretrain[int(seed)] = p
                for kind, jid in ids.get("rollouts", {}).items():
                    if jid in seen:
                        continue
                    seen.add(jid)
                    ro = load_rollout(out, jid)
                    if ro is not None:
                        ser.rollouts.setdefault(kind, {})[int(seed)] = ro
            series.append(ser)
        exps.append(ExperimentResults(m["experiment"], m.get("figure", ""), m.get("title", m["experiment"]),
                               m.get("description", ""), m.get("scale", {}), series,
                               m.get("section", m["experiment"])))
    order = ["comparison", "transfer-range", "period", "ablation", "primitive-quality", "trajectories"]
    exps.sort(key=lambda e: order.index(e.name) if e.name in order else len(order))
    return exps
