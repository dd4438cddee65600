"""The paper's claims as a checklist evaluated from the data.

Each claim compares summaries across seeds (:class:`~hatrl.analysis.stats.Summary`) by their 95% bootstrap CIs:

* ``A > B`` **holds** when A's CI lies entirely above B's, is **reversed** when it lies entirely below, and is
  **inconclusive** when they overlap. Separated CIs is a conservative test (it is stricter than a test of the
  difference), which suits a checklist: "holds" means the data leave no doubt at this number of seeds.
* "insensitive to P" **holds** when no P's CI lies entirely below the best P's and every P keeps at least
  :data:`INSENSITIVE_MIN` of the best mean; it is **reversed** when some P's CI lies entirely below the best's
  (a detectable sensitivity), **inconclusive** otherwise (no separation, but a mean that far below).
* With fewer than 2 seeds on a side a CI means nothing: **insufficient data**.
* A claim about a series the results directory does not hold (its experiment ran without that method) is
  **not run**: it stays in the checklist, so no claim of the paper drops out of the report unseen.
"""

from __future__ import annotations

from dataclasses import dataclass

from hatrl.analysis.stats import Summary

HOLDS, INCONCLUSIVE, REVERSED, NO_DATA, NOT_RUN = "holds", "inconclusive", "reversed", "insufficient data", "not run"
MIN_SEEDS = 2
INSENSITIVE_MIN = 0.8
MARK = {HOLDS: "✅", INCONCLUSIVE: "❔", REVERSED: "❌", NO_DATA: "⏳", NOT_RUN: "➖"}


@dataclass(frozen=True)
class Verdict:
    status: str
    evidence: str


@dataclass(frozen=True)
class Claim:
    """One checklist line."""

    experiment: str
    text: str
    verdict: Verdict

    def markdown(self) -> str:
        return f"| {MARK[self.verdict.status]} {self.verdict.status} | {self.text} | {self.verdict.evidence} |"


def greater(a: Summary | None, b: Summary | None, name_a: str = "A", name_b: str = "B",
            higher_is_better: bool = True) -> Verdict:
    """``a > b`` (or ``a < b`` when ``higher_is_better`` is False) judged by CI separation."""
    if a is None or b is None or a.n < MIN_SEEDS or b.n < MIN_SEEDS:
        na, nb = (a.n if a else 0), (b.n if b else 0)
        return Verdict(NO_DATA, f"{name_a}: n={na}, {name_b}: n={nb} (need >= {MIN_SEEDS} seeds each)")
    ev = f"{name_a} {a.fmt()} vs {name_b} {b.fmt()} (n={a.n}, {b.n})"
    above, below = a.ci_lo > b.ci_hi, a.ci_hi < b.ci_lo
    if not higher_is_better:
        above, below = below, above
    if above:
        return Verdict(HOLDS, ev)
    if below:
        return Verdict(REVERSED, ev)
    return Verdict(INCONCLUSIVE, ev)


def insensitive(by_x: dict[float, Summary], best_label: str = "P") -> Verdict:
    """"Performance is insensitive to x": see the module docstring. ``by_x`` holds raw (not normalized)
    final returns per setting."""
    usable = {x: s for x, s in by_x.items() if s.n >= MIN_SEEDS}
    if len(usable) < 2:
        return Verdict(NO_DATA, f"{len(usable)} settings with >= {MIN_SEEDS} seeds (need 2)")
    best_x = max(usable, key=lambda x: usable[x].mean)
    best = usable[best_x]
    below = [x for x, s in usable.items() if s.ci_hi < best.ci_lo]
    ratio = {x: (s.mean / best.mean if best.mean > 0 else float("nan")) for x, s in usable.items()}
    ev = f"best {best_label}={best_x:g}: {best.fmt()}; " + ", ".join(
        f"{best_label}={x:g}: {ratio[x]:.2f}x" for x in sorted(usable))
    if below:
        return Verdict(REVERSED, ev + f"; CI below the best's at {best_label}=" + ", ".join(f"{x:g}" for x in below))
    if all(r >= INSENSITIVE_MIN for r in ratio.values()):
        return Verdict(HOLDS, ev)
    return Verdict(INCONCLUSIVE, ev + f" (a mean below {INSENSITIVE_MIN:.0%} of the best, CIs overlapping)")
