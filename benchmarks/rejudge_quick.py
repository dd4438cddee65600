"""``results/quick`` judged again by the report's current claim rule, where its runs were never committed.

``results/quick/report.md`` was written by the rule the report used then (two 95% percentile-bootstrap CIs that
do not overlap). Its deterministic evaluations (``rollouts/``) and manifests are committed, its runs' progress
CSVs were not (``results/quick/NOTES.md``), so ``hatrl report results/quick`` cannot rebuild it. This script
rebuilds every claim of it with today's rule (``hatrl.analysis.claims``):

* claims on the deterministic evaluations (task reward, goals, distance, random-w spread, distance to a goal)
  from the committed rollouts, seed by seed, as ``hatrl report`` would;
* claims on the training return (final return) from the committed report's final-return tables: at 3 seeds a
  95% percentile-bootstrap CI of the mean is exactly [min, max] (the all-min resample has probability
  1/27 = 3.7% > 2.5%), so the seeds' values are (lo, 3·mean − lo − hi, hi), to the table's 0.1. Which seed had
  which value is lost, so these claims are judged unpaired (Welch) even where both arms share their
  pretrainings (MCP on arc 1 and arc 4; the period's settings): with a positive seed effect that is the more
  cautious test.

It writes ``results/quick/claims.md``: every claim of the committed report, its verdict then and now, and
today's evidence (claims the report has gained since, like the mean return over the run, need the curves).

    python benchmarks/rejudge_quick.py
"""

from __future__ import annotations

import re
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
QUICK = ROOT / "results" / "quick"
ROW = re.compile(r"^\| (?P<panel>[^|]+) \|(?: (?P<x>[^|]+) \|)? (?P<label>[^|]+) \| (?P<mean>[-\d.]+) \| [-\d.]+ \| "
                 r"\[(?P<lo>[-\d.]+), (?P<hi>[-\d.]+)\] \| (?P<n>\d+)/\d+ \| [^|]+ \|$")
CLAIM = re.compile(r"^\| \S+ (?P<status>holds|inconclusive|reversed|insufficient data|not run) \| (?P<text>[^|]+) \|")


def finals_from_report(text: str) -> dict[tuple[str, str, str], list[float]]:
    """(panel, x as printed or '', label) -> the seeds' final returns, from the report's final-return tables."""
    out = {}
    for line in text.splitlines():
        m = ROW.match(line)
        if not m:
            continue
        n, mean, lo, hi = int(m["n"]), float(m["mean"]), float(m["lo"]), float(m["hi"])
        if n > 3:
            raise SystemExit(f"{m['label']}: {n} seeds, whose values a CI does not give back")
        vals = {1: [mean], 2: [lo, hi], 3: [lo, 3 * mean - lo - hi, hi]}.get(n, [])
        x = (m["x"] or "").strip()
        out[(m["panel"].strip(), "" if x == "–" else x, m["label"].strip())] = vals
    return out


def main() -> None:
    from hatrl.analysis.claims import HEADER, MARK
    from hatrl.analysis.report import SECTIONS
    from hatrl.analysis.results import Run, load_results

    text = (QUICK / "report.md").read_text()
    before = {m["text"].strip(): m["status"] for m in map(CLAIM.match, text.splitlines()) if m}
    finals = finals_from_report(text)
    exps = load_results(QUICK)
    for e in exps:
        for k, s in enumerate(e.series):
            vals = finals.get((s.panel, "" if s.x is None else f"{s.x:g}", s.label), [])
            cfg = {"ppo": {"n_steps": 1}, "n_envs": 1, "total_steps": 1}
            # seeds of their own (no seed in common with another arm): order unknown, so never paired
            s.runs = {10_000 + 100 * k + i: Run(f"recovered/{i}", cfg, np.array([1.0]), np.array([v]))
                      for i, v in enumerate(vals)}
    with tempfile.TemporaryDirectory() as tmp:
        built = [c for e in exps for c in SECTIONS[e.section](e, Path(tmp)).claims]
    # only the committed report's claims: those the report has gained since (the mean return over the run, the
    # goals reached) would need the runs' curves, or were not judged then
    claims = [c for c in built if c.text in before]
    now = {c.text: c.verdict.status for c in claims}
    assert len(now) == len(claims), "two claims of one text"
    missing = sorted(set(before) - set(now))
    if missing:
        raise SystemExit(f"claims of the committed report not rebuilt: {missing}")
    changed = [(t, before[t], now[t]) for t in before if before[t] != now[t]]
    counts = {k: sum(v == k for v in now.values()) for k in MARK}
    lines = ["# `results/quick`: the claims judged again by the current rule", "",
             "Written by `python benchmarks/rejudge_quick.py` from the committed `report.md` (its final-return "
             "tables) and the committed rollouts; the rule is `hatrl.analysis.claims`'s (a 95% CI of the "
             "difference; [`docs/decisions/verdicts.md`](../../docs/decisions/verdicts.md)); `report.md` keeps the "
             "verdicts of the rule it was written with (two CIs that do not overlap). Training-return claims are "
             "judged unpaired from the seeds' values recovered from the report's CIs (the script says how).", "",
             "Now: " + ", ".join(f"{v} {k}" for k, v in counts.items()) + "; then: " +
             ", ".join(f"{sum(v == k for v in before.values())} {k}" for k in MARK) +
             f". {len(changed)} verdicts changed:", ""]
    lines += ["| claim | then | now |", "|---|---|---|"]
    lines += [f"| {t} | {MARK[a]} {a} | {MARK[b]} {b} |" for t, a, b in changed]
    lines += ["", "## Every claim, as judged now", "", HEADER] + [c.markdown() for c in claims] + [""]
    out = QUICK / "claims.md"
    out.write_text("\n".join(lines))
    print("\n".join(lines[:8 + len(changed) + 2]))
    print(f"wrote {out}", file=sys.stderr)


if __name__ == "__main__":
    main()
