"""The paper's claims as a checklist evaluated from the data, each judged by a test on the difference.

A claim compares two arms (:class:`Arm`: one value per seed, and the pretraining each seed started from):

* ``A > B`` **holds** when the two-sided :data:`LEVEL` CI of ``mean(A) - mean(B)`` lies above 0, is **reversed**
  when it lies below, **inconclusive** otherwise (:func:`hatrl.analysis.difference.difference_ci`: Welch's
  interval; the paired t interval where seed ``s`` of both arms starts from one pretraining). Each wrong
  verdict on equal arms has probability at most ``(1 - LEVEL) / 2``, checked by simulation for 2-10 seeds
  (``tests/analysis/test_verdicts.py``). An inconclusive claim states how many seeds per arm would separate the
  observed difference with 80% power (:func:`~hatrl.analysis.difference.seeds_needed`, up to the paper's 10).
* "insensitive to P" **holds** when every pair of settings' difference lies within ``±(1 - INSENSITIVE_MIN)`` of
  the best mean (CIs at ``LEVEL`` split over the pairs, Bonferroni), is **reversed** when some pair's CI lies
  entirely beyond that margin, **inconclusive** otherwise.
* **No verdict from too little** (**insufficient data**): an arm with fewer than :data:`MIN_SEEDS` seeds, or
  whose seeds share a pretraining (their spread is the transfer's, not the method's), gets no holds or
  reversed; the evidence says what its numbers are a spread of.
* A claim about a series the results directory does not hold (its experiment ran without that method) is
  **not run**: it stays in the checklist, so no claim of the paper drops out of the report unseen.

Beside the test, rliable's view (Agarwal et al. 2021): each arm's IQM with its stratified-bootstrap CI and the
probability that a seed of A beats a seed of B. Why this test, and what it changes: ``docs/decisions/verdicts.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from itertools import combinations

import numpy as np

from hatrl.analysis.difference import difference_ci, iqm_ci, poi_ci, seeds_needed
from hatrl.errors import ConfigError

HOLDS, INCONCLUSIVE, REVERSED, NO_DATA, NOT_RUN = "holds", "inconclusive", "reversed", "insufficient data", "not run"
LEVEL = 0.95
"""The confidence level of every claim's interval (two-sided: each direction errs at most 2.5%)."""
MIN_SEEDS = 3
"""Independent seeds an arm needs before its claims get a verdict."""
MAX_SEEDS = 10
"""The most seeds a "seeds needed" estimate considers: the paper's count."""
POWER = 0.8
INSENSITIVE_MIN = 0.8
MARK = {HOLDS: "✅", INCONCLUSIVE: "❔", REVERSED: "❌", NO_DATA: "⏳", NOT_RUN: "➖"}
HEADER = ("| verdict | claim | difference A − B [95% CI] (test) | rliable's view: IQM [95% CI], P(A > B) "
          "| seeds for 80% power |\n|---|---|---|---|---|")
"""The claims table's header (:meth:`Claim.markdown` writes its rows)."""


@dataclass(frozen=True)
class Arm:
    """One arm of a claim: a value per seed, and the pretraining each seed's run started from."""

    name: str
    values: dict[int, float]
    """By seed, finite values only (:meth:`of` drops the others)."""
    pretrain: dict[int, str | None] = field(default_factory=dict)
    """By seed: the id of the pretraining run it started from; None (or absent): none of its own to share."""

    @classmethod
    def of(cls, name: str, values: dict[int, float], pretrain: dict[int, str | None] | None = None) -> Arm:
        v = {int(s): float(x) for s, x in values.items() if x is not None and math.isfinite(float(x))}
        return cls(name, v, {s: (pretrain or {}).get(s) for s in v})

    @property
    def n(self) -> int:
        return len(self.values)

    def array(self, seeds: list[int] | None = None) -> np.ndarray:
        return np.array([self.values[s] for s in (sorted(self.values) if seeds is None else seeds)])

    @property
    def pretrainings(self) -> int:
        """Distinct starting points among the seeds (a seed without a pretraining is one of its own)."""
        shared = {p for p in self.pretrain.values() if p is not None}
        return len(shared) + sum(p is None for p in self.pretrain.values())

    def why_no_verdict(self) -> str | None:
        """What this arm's numbers are a spread of when they cannot carry a verdict; None when they can."""
        if self.n == 0:
            return f"{self.name}: no finished seed"
        if self.pretrainings < self.n:
            one = "one pretraining" if self.pretrainings == 1 else f"{self.pretrainings} pretrainings"
            return f"{self.name}: {self.n} seeds from {one}, the spread of its transfer alone"
        if self.n < MIN_SEEDS:
            return f"{self.name}: {self.n} seed{'s' if self.n > 1 else ''} (a verdict needs >= {MIN_SEEDS})"
        return None

    def fmt(self) -> str:
        v = self.array()
        return f"{v.mean():.1f}" if v.size else "–"


@dataclass(frozen=True)
class Verdict:
    status: str
    evidence: str
    """The difference, its CI and the test (or why there is no verdict)."""
    view: str = ""
    """rliable's view: IQMs with stratified-bootstrap CIs, the probability of improvement."""
    seeds: str = ""
    """Seeds per arm that would separate the observed difference at 80% power (inconclusive claims)."""


@dataclass(frozen=True)
class Claim:
    """One checklist line."""

    experiment: str
    text: str
    verdict: Verdict

    def markdown(self) -> str:
        v = self.verdict
        return f"| {MARK[v.status]} {v.status} | {self.text} | {v.evidence} | {v.view or '–'} | {v.seeds or '–'} |"


def _paired_seeds(a: Arm, b: Arm) -> list[int] | None:
    """The seeds both arms ran where each seed of both started from one pretraining; None unless every common
    seed did (then the arms are paired by seed)."""
    common = sorted(set(a.values) & set(b.values))
    if common and all(a.pretrain.get(s) is not None and a.pretrain.get(s) == b.pretrain.get(s) for s in common):
        return common
    return None


def _view(a: Arm, b: Arm) -> str:
    if a.n == 0 or b.n == 0:
        return ""
    (ia, la, ha), (ib, lb, hb) = iqm_ci(a.array()), iqm_ci(b.array())
    p, lo, hi = poi_ci(a.array(), b.array())
    return (f"IQM {a.name} {ia:.1f} [{la:.1f}, {ha:.1f}], {b.name} {ib:.1f} [{lb:.1f}, {hb:.1f}]; "
            f"P({a.name} > {b.name}) = {p:.2f} [{lo:.2f}, {hi:.2f}]")


def greater(a: Arm | None, b: Arm | None, higher_is_better: bool = True) -> Verdict:
    """``a > b`` (``a < b`` when ``higher_is_better`` is False), judged by the CI of their difference."""
    if a is None or b is None:
        raise ConfigError("greater() needs two arms; a claim whose series is missing is 'not run'")
    view = _view(a, b)
    why = [w for w in (a.why_no_verdict(), b.why_no_verdict()) if w]
    if why:
        return Verdict(NO_DATA, f"{a.name} {a.fmt()}, {b.name} {b.fmt()}; no verdict: " + "; ".join(why), view)
    paired = _paired_seeds(a, b)
    if paired is not None and len(paired) < MIN_SEEDS:
        return Verdict(NO_DATA, f"{len(paired)} seeds in common, paired by pretraining (a verdict needs >= "
                                f"{MIN_SEEDS})", view)
    xa, xb = (a.array(paired), b.array(paired)) if paired else (a.array(), b.array())
    ci = difference_ci(xa, xb, LEVEL, paired=paired is not None)
    test = (f"paired t, {len(paired)} seeds sharing their pretrainings" if paired
            else f"Welch, n = {a.n}, {b.n}, df {float(ci.df):.1f}")
    ev = f"{a.name} − {b.name} = {float(ci.diff):.1f} [{float(ci.lo):.1f}, {float(ci.hi):.1f}] ({test})"
    above, below = float(ci.lo) > 0, float(ci.hi) < 0
    if not higher_is_better:
        above, below = below, above
    if above:
        return Verdict(HOLDS, ev, view)
    if below:
        return Verdict(REVERSED, ev, view)
    if paired:
        d = xa - xb
        n = seeds_needed(float(d.mean()), 0.0, 0.0, paired=True, sd_diff=float(d.std(ddof=1)), level=LEVEL,
                         power=POWER, max_seeds=MAX_SEEDS)
    else:
        n = seeds_needed(float(ci.diff), float(xa.std(ddof=1)), float(xb.std(ddof=1)), level=LEVEL, power=POWER,
                         max_seeds=MAX_SEEDS)
    return Verdict(INCONCLUSIVE, ev, view, f"{n} per arm" if n else f"more than {MAX_SEEDS}")


def insensitive(by_x: dict[float, Arm], best_label: str = "P") -> Verdict:
    """"Performance is insensitive to x": see the module docstring. ``by_x`` holds raw (not normalized) final
    returns per setting."""
    if len(by_x) < 2:
        return Verdict(NO_DATA, f"{len(by_x)} settings (need 2)")
    why = [w for w in (arm.why_no_verdict() for arm in by_x.values()) if w]
    if why:
        return Verdict(NO_DATA, "no verdict: " + "; ".join(why))
    best_x = max(by_x, key=lambda x: by_x[x].array().mean())
    margin = (1 - INSENSITIVE_MIN) * abs(by_x[best_x].array().mean())
    pairs = list(combinations(sorted(by_x), 2))
    level = 1 - (1 - LEVEL) / len(pairs)
    inside, beyond = [], []
    for x, y in pairs:
        a, b = by_x[x], by_x[y]
        paired = _paired_seeds(a, b)
        ci = difference_ci(a.array(paired), b.array(paired), level, paired=True) if paired and \
            len(paired) >= 2 else difference_ci(a.array(), b.array(), level)
        lo, hi = float(ci.lo), float(ci.hi)
        inside.append(-margin < lo and hi < margin)
        if lo > margin or hi < -margin:
            beyond.append(f"{best_label}={x:g} − {best_label}={y:g}: [{lo:.1f}, {hi:.1f}]")
    ev = (f"best {best_label}={best_x:g}: {by_x[best_x].fmt()}; every pair's difference against ±{margin:.1f} "
          f"({1 - INSENSITIVE_MIN:.0%} of the best), {level:.1%} CIs (Bonferroni over {len(pairs)} pairs)")
    if beyond:
        return Verdict(REVERSED, ev + "; beyond it: " + ", ".join(beyond))
    if all(inside):
        return Verdict(HOLDS, ev + ": all within")
    return Verdict(INCONCLUSIVE, ev + ": not all CIs within it")
