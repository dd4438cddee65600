"""The documents' result tables are the committed results' numbers, not pasted by hand: the demo's table
(``docs/demo.md``) against ``results/demo``'s rollouts, and the claims table at the top of the README against
the report it quotes: the four-seed comparison made with the pretraining's PPO (``results/standard-pretraining-ppo``,
frozen when the transfer settings changed)."""

from __future__ import annotations

import re
from pathlib import Path

from hatrl.analysis.report import eval_values
from hatrl.analysis.results import load_results

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
DEMO_PAGE = (ROOT / "docs" / "demo.md").read_text()


def _table_after(marker: str, text: str = README) -> list[list[str]]:
    """The cells of the table of ``text`` whose header row holds ``marker``, the header and rule rows left out."""
    assert marker in text, f"no table headed {marker!r}"
    rows = []
    for line in text.split(marker, 1)[1].split("\n", 1)[1].splitlines():
        if not line.startswith("|"):
            if rows:
                break
            continue
        rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows[1:]


def test_the_demo_table_is_results_demo():
    series = {s.method: s for s in load_results(ROOT / "results" / "demo")[0].series}
    rows = _table_after("| arm (100k transfer steps, 2 seeds from one pretraining)", DEMO_PAGE)
    arms = {"HAT, source gating kept": "hat-keep", "HAT (paper: fresh gating)": "hat", "MCP (fresh gating)": "mcp",
            "Scratch": "scratch"}
    assert [r[0] for r in rows] == list(arms)
    for (name, goals, task), key in zip(rows, arms.values(), strict=True):
        v = eval_values(series[key])
        assert goals.strip("*") == ", ".join(f"{v['goals reached'][s]:.1f}" for s in (0, 1)), name
        assert task == ", ".join(f"{v['task reward'][s]:.0f}" for s in (0, 1)), name


def test_the_claims_table_at_the_top_is_the_report_it_quotes():
    report = (ROOT / "results" / "standard-pretraining-ppo" / "report.md").read_text()
    assert "results/standard-pretraining-ppo/report.md" in README.split("| claim | ends higher")[0]
    claims = {}
    for line in report.splitlines():
        m = re.match(r"\| \S+ (holds|inconclusive|reversed) \| ([^|]+) \| [^|]*= ([-\d.]+) \[([-\d.]+), ([-\d.]+)\]"
                     r"[^|]*\| [^|]* \| ([^|]+) \|$", line)
        if m:
            claims[m[2].strip()] = (m[1], m[3], m[4], m[5], m[6].strip())
    rows = _table_after("| claim | ends higher: final training return |")
    columns = ("TransAntContinuousGoal", "TransAntContinuousGoal (mean return over the run)",
               "TransAntContinuousGoal in task reward (deterministic evaluation)",
               "TransAntContinuousGoal in goals reached (deterministic evaluation)")
    checked = 0
    for row in rows:
        if row[0].startswith("HAT > Option-Critic"):
            continue
        other = row[0].removeprefix("HAT > ")
        for cell, col in zip(row[1:], columns, strict=True):
            text = (f"HAT learns faster than {other} on {col.split(' ', 1)[0]} (mean return over the run)"
                    if "mean return" in col else f"HAT > {other} on {col}")
            status, diff, lo, hi, seeds = claims[text]
            seeds = "> 10" if seeds.startswith("more than") else seeds.split()[0]
            assert cell == f"{'❔' if status == 'inconclusive' else ('✅' if status == 'holds' else '❌')} " \
                           f"{diff} [{lo}, {hi}]; {seeds}", text
            checked += 1
    assert checked == 12


def test_the_comparison_table_at_the_top_is_results_standard():
    """The headline table of the 5-seed comparison: every arm's goals per seed and mean [95% CI] are
    ``results/standard``'s deterministic evaluations (the report's numbers), and the standing level's step per
    seed is the transfer study's reading of the same runs' training return."""
    import sys

    from hatrl.analysis.stats import Summary

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import transfer_study as ts

    series = {s.method: s for s in load_results(ROOT / "results" / "standard")[0].series}
    rows = _table_after("| arm (tuned transfer) | seed 0 | seed 1 | seed 2 | seed 3 | seed 4 |")
    arms = {"**HAT**": ("hat", "HAT"), "HAT, uniform fresh gates": ("hat-uniform", "HAT, uniform fresh gates"),
            "MCP": ("mcp", "MCP"), "Finetune (": ("finetune", "Finetune"), "Scratch": ("scratch", "Scratch"),
            "`hat-keep`": ("hat-keep", "hat-keep")}
    seen = []
    for row in rows:
        key = next((k for k in arms if row[0].startswith(k)), None)
        if key is None:
            continue
        method, study_arm = arms[key]
        goals = eval_values(series[method])["goals reached"]
        assert row[1:6] == [f"{goals[s]:.1f}" if s in goals else "–" for s in range(5)], row[0]
        assert row[6].replace("*", "") == Summary.of(list(goals.values())).fmt(2), row[0]
        left = {r["seed"]: r["left"] for r in ts._arm_seeds(ROOT / "results" / "standard", ts.AFTER_ARMS[study_arm])}
        assert row[7] == ", ".join(f"{v // 1000}k" if v else "never" for _, v in sorted(left.items())), row[0]
        before = ts._arm_seeds(ROOT / "results" / "standard", ts.BEFORE_ARMS.get(study_arm, "none"))
        if study_arm == "Scratch":
            assert row[8] == "the same runs"
        else:
            assert row[8] == (", ".join(f"{r['goals1m']:.1f}" for r in before) if before else "–"), row[0]
        seen.append(method)
    assert sorted(seen) == sorted(m for m, _ in arms.values())
