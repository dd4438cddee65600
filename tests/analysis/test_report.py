"""The report from synthetic results directories: statistics equal hand-computed values, claims, figures."""

from __future__ import annotations

import re

import numpy as np
import pytest
from synth import write_experiment, write_run

from hatrl.analysis.curves import plot_learning_curves
from hatrl.analysis.results import load_results
from hatrl.cli import main

HAT, FT, MCP = [100.0, 102.0, 98.0], [50.0, 52.0, 48.0], [90.0, 110.0, 70.0]


@pytest.fixture
def results(tmp_path):
    out = tmp_path / "res"
    write_experiment(out, "comparison", [
        {"panel": "TransAntContinuousGoal", "label": "HAT", "finals": HAT},
        {"panel": "TransAntContinuousGoal", "label": "Finetune", "finals": FT},
        {"panel": "TransAntContinuousGoal", "label": "MCP", "finals": MCP},
        {"panel": "TransAntContinuousGoal", "label": "Scratch", "finals": [150.0, 151.0, 152.0]},
        {"panel": "WalkerHalfSlope", "label": "HAT", "finals": [5.0]},  # one seed only: insufficient data
        {"panel": "WalkerHalfSlope", "label": "MCP", "finals": [4.0, 3.0]},
    ], seeds=3)
    write_experiment(out, "transfer-range", [
        {"panel": f"AntArc{i}", "label": lab, "x": float(i), "finals": [v + i, v + i + 1, v + i - 1]}
        for i in range(1, 5) for lab, v in (("HAT", 100.0), ("MCP", 150.0 - 30 * i), ("Finetune", 60.0))
    ], seeds=3)
    write_experiment(out, "period", [
        {"panel": "TransAntContinuousGoal", "label": f"HAT P={p}", "x": float(p), "finals": [10.0, 10.5, 9.5]}
        for p in (1, 5, 20)
    ], seeds=3)
    traj = {"episodes": [{"xy": [[0, 0], [1, 1], [2, 3]], "goal": [-2.5, 4.3], "return": 1.0, "reached": False,
                          "min_distance": 4.0, "steps": 2}], "reached_fraction": 0.0, "min_distance_mean": 4.0}
    rw = {"samples": [{"w": [0.5] * 8, "xy": [[0, 0], [0.5 * k, k]]} for k in range(3)], "spread": 1.0}
    write_experiment(out, "trajectories", [
        {"panel": "AntArc3", "label": lab, "x": float(x), "finals": [1.0, 1.0],
         "rollouts": {"goal": [traj, traj, traj]}} for lab in ("HAT", "MCP") for x in (1000, 2000)], seeds=3)
    write_experiment(out, "ablation", [
        {"panel": "AntContinuousGoal (random w)", "label": lab, "target": None, "finals": [1.0, 1.0, 1.0],
         "rollouts": {"random-weights": [{**rw, "spread": s} for s in spreads]}}
        for lab, spreads in (("HAT", [3.0, 3.2, 3.1]), ("HAT w/o DR", [0.5, 0.7, 0.6]))], seeds=3)
    return out


def row(report: str, *cells: str) -> str:
    return next(line for line in report.splitlines() if all(c in line for c in cells))


def test_report_statistics_claims_and_figures(results, capsys):
    assert main(["report", str(results)]) == 0
    assert capsys.readouterr().out.strip() == f"report: {results / 'report.md'}"
    rep = (results / "report.md").read_text()
    # table: mean, IQM and CI of the final returns, computed by hand (the curves end flat at the final value)
    r = row(rep, "| TransAntContinuousGoal |", "| HAT |")
    assert f"| {np.mean(HAT):.1f} | {np.mean(HAT):.1f} |" in r and "| 3/3 | 2k |" in r
    # by hand: a resampled mean of (100, 102, 98) is 98 (all three 98) with probability 1/27 = 3.7% > 2.5%, so the
    # 2.5% quantile of the bootstrap distribution is exactly 98, and by symmetry the 97.5% one is 102
    assert "| [98.0, 102.0] |" in r
    # the claims checklist
    assert "holds | HAT > Finetune on TransAntContinuousGoal" in rep
    assert "inconclusive | HAT > MCP on TransAntContinuousGoal" in rep
    assert "reversed | HAT > Scratch on TransAntContinuousGoal" in rep
    assert "insufficient data | HAT > MCP on WalkerHalfSlope" in rep
    # how fast: the mean return over the run, by hand 0.775 x the final (a linear rise to it over the first 10 of
    # 20 updates: (5.5 + 10) / 20), so HAT's mean of the three is 0.775 x 100
    r = row(rep, "| HAT learns faster than Finetune on TransAntContinuousGoal (mean return over the run) |")
    assert "✅ holds" in r and "HAT − Finetune = 38.8 [" in r and "IQM HAT 77.5 [" in r and ", Finetune 38.8 [" in r
    assert "inconclusive | HAT learns faster than MCP on TransAntContinuousGoal" in rep
    assert "reversed | HAT learns faster than Scratch on TransAntContinuousGoal" in rep
    assert "holds | MCP falls below Finetune on arc 4" in rep  # MCP 30 vs Finetune 60 on arc 4
    assert "reversed | HAT > MCP on arc 1" in rep and "holds | HAT > MCP on arc 4" in rep
    assert "holds | MCP's return falls from arc 1 to arc 4" in rep
    assert "holds | performance is insensitive to P on TransAntContinuousGoal" in rep
    assert "holds | DR diversifies the primitives" in rep
    assert "inconclusive | HAT gets nearer the arc-3 goal than MCP" in rep
    # every figure inline, PNG and PDF on disk
    pngs = re.findall(r"\]\((figures/[^)]+\.png)\)", rep)
    assert len(pngs) == 8
    for p in pngs:
        assert (results / p).stat().st_size > 1000 and (results / p).with_suffix(".pdf").exists()


def test_unfinished_runs_do_not_count(results):
    run = "runs/comparison/TransAntContinuousGoal/Finetune//seed0"
    write_run(results, run, [1.0] * 5)  # rewrite as 5 updates...
    cfg = (results / run / "config.json").read_text().replace('"total_steps": 500', '"total_steps": 2000')
    (results / run / "config.json").write_text(cfg)  # ...of a 20-update budget: unfinished
    exp = next(e for e in load_results(results) if e.name == "comparison")
    s = exp.find("TransAntContinuousGoal", "finetune")
    assert sorted(s.runs) == [1, 2] and s.planned == 3 and s.finals().mean == pytest.approx(50.0)


def test_the_mean_return_over_a_run_leaves_out_the_rows_before_the_first_episode(tmp_path):
    from hatrl.analysis.results import load_run

    write_run(tmp_path, "a", [None, 2.0, 4.0, 9.0])
    r = load_run(tmp_path, "a")
    assert r.mean_return() == pytest.approx(5.0) and r.final_return() == pytest.approx(9.0)
    write_run(tmp_path, "b", [None, None])
    assert np.isnan(load_run(tmp_path, "b").mean_return())


def test_plot_learning_curves_still_works(tmp_path):
    write_run(tmp_path, "a", [1.0, 2.0, None, 3.0])
    png = plot_learning_curves({"A": tmp_path / "a"}, tmp_path / "a.png", title="t")
    assert png.exists() and png.stat().st_size > 1000


def _evaluation(progress: float, survive: float, goals: float) -> dict:
    return {"return_mean": progress + survive - 3.0, "episodes": 5, "length_mean": 1000.0,
            "reward_terms_mean": {"reward_progress": progress - 1.0, "reward_reach": 1.0, "reward_survive": survive,
                                  "reward_ctrl": -2.0, "reward_contact": -1.0},
            "info_at_end_mean": {"goals_reached": goals, "distance_to_goal": 3.0}}


def test_report_tabulates_task_reward_of_the_deterministic_evaluations_and_claims_on_it(tmp_path):
    out = tmp_path / "res"
    # HAT: more return (survival) but less task reward than Finetune: the two claims must disagree
    write_experiment(out, "comparison", [
        {"panel": "TransAntContinuousGoal", "label": "HAT", "finals": [900.0, 905.0, 910.0],
         "rollouts": {"evaluate": [_evaluation(p, 950.0, g) for p, g in ((10.0, 0.0), (12.0, 0.2), (14.0, 0.0))]}},
        {"panel": "TransAntContinuousGoal", "label": "Finetune", "finals": [500.0, 505.0, 510.0],
         "rollouts": {"evaluate": [_evaluation(p, 400.0, g) for p, g in ((60.0, 1.0), (70.0, 1.2), (80.0, 0.8))]}},
    ], seeds=3)
    assert main(["report", str(out)]) == 0
    rep = (out / "report.md").read_text()
    r = row(rep, "| TransAntContinuousGoal |", "| HAT |", "goals reached")
    # task reward = progress + reach (survive, ctrl and contact left out) = the given progress values; mean 12
    assert "| 12.0 [" in r and "goals reached: 0.07 [" in r and "| 3/3 |" in r
    assert "| s0 0.0, s1 0.2, s2 0.0 |" in r  # each seed's skill beside the mean
    assert "| 959.0 [" in r  # the deterministic return: 12 + 950 - 3
    assert "holds | HAT > Finetune on TransAntContinuousGoal" in rep  # by return
    assert "reversed | HAT > Finetune on TransAntContinuousGoal in task reward" in rep
    # and by the skill itself: HAT's 0.0-0.2 goals against Finetune's 0.8-1.2
    assert "reversed | HAT > Finetune on TransAntContinuousGoal in goals reached (deterministic evaluation)" in rep


def test_the_planar_tasks_claim_on_obstacles_passed(tmp_path):
    """The walker's and cheetah's skill measure is the obstacles passed (slopes, walls, terrace steps), ahead of
    the distance they also report; the claims and the evaluation table use it."""
    out = tmp_path / "res"

    def ev(passed: float, x: float) -> dict:
        e = _evaluation(10.0, 900.0, 0.0)
        e["info_at_end_mean"] = {"obstacles_passed": passed, "x_position": x}
        return e

    write_experiment(out, "comparison", [
        {"panel": "HalfCheetahTerrace", "label": "HAT", "finals": [900.0, 905.0, 910.0],
         "rollouts": {"evaluate": [ev(p, 3.0) for p in (10.0, 11.0, 12.0)]}},
        {"panel": "HalfCheetahTerrace", "label": "MCP", "finals": [900.0, 905.0, 910.0],
         "rollouts": {"evaluate": [ev(p, 30.0) for p in (1.0, 2.0, 3.0)]}},
    ], seeds=3)
    assert main(["report", str(out)]) == 0
    rep = (out / "report.md").read_text()
    assert "holds | HAT > MCP on HalfCheetahTerrace in obstacles passed (deterministic evaluation)" in rep
    r = row(rep, "| HalfCheetahTerrace |", "| HAT |", "obstacles passed")
    assert "obstacles passed: 11.00 [" in r and "| s0 10.0, s1 11.0, s2 12.0 |" in r
    assert "x at the end" not in rep


def test_report_tabulates_the_pretrained_policies_on_their_source_task(tmp_path):
    out = tmp_path / "res"
    src = [_evaluation(p, 990.0, g) for p, g in ((1.0, 0.0), (3.0, 0.0), (5.0, 0.0))]
    write_experiment(out, "comparison", [
        {"panel": "TransAntContinuousGoal", "label": "HAT", "finals": [900.0, 905.0, 910.0],
         "source": "AntContinuousGoal", "pretrain_finals": [950.0, 960.0, 970.0],
         "rollouts": {"evaluate-source": src}},
        {"panel": "TransAntContinuousGoal", "label": "Scratch", "finals": [500.0, 505.0, 510.0]},
    ], seeds=3)
    assert main(["report", str(out)]) == 0
    rep = (out / "report.md").read_text()
    assert "Deterministic evaluation of each pretrained policy on its source task" in rep
    r = row(rep, "| AntContinuousGoal |", "| hat (HAT) |", "goals reached")
    assert "| 3.0 [" in r and "goals reached: 0.00 [" in r and "| 3/3 |" in r  # task reward: mean progress 3
    assert "| Scratch |" not in rep.split("on its source task")[1].split("\n\n")[1]  # no pretraining, no row


def test_the_comparison_draws_the_skill_reached_beside_what_each_pretraining_reached(tmp_path):
    """The skill figure's data are each arm's per-seed goals after the transfer and its pretraining's on the
    source task; an arm without evaluations is left out, Scratch has no source values."""
    from hatrl.analysis.report import skill_panels

    out = tmp_path / "res"
    write_experiment(out, "comparison", [
        {"panel": "TransAntContinuousGoal", "label": "HAT", "finals": [900.0, 905.0],
         "source": "AntContinuousGoal", "pretrain_finals": [950.0, 960.0],
         "rollouts": {"evaluate": [_evaluation(1.0, 900.0, g) for g in (13.7, 17.9)],
                      "evaluate-source": [_evaluation(1.0, 900.0, g) for g in (11.0, 19.0)]}},
        {"panel": "TransAntContinuousGoal", "label": "Scratch", "finals": [500.0, 505.0],
         "rollouts": {"evaluate": [_evaluation(1.0, 900.0, g) for g in (6.9, 13.7)]}},
        {"panel": "TransAntContinuousGoal", "label": "MCP", "finals": [500.0, 505.0]},
    ], seeds=2)
    exp = next(e for e in load_results(out) if e.name == "comparison")
    [(panel, measure, arms)] = skill_panels([(p, [s for s in exp.series if s.panel == p]) for p in exp.panels()])
    assert (panel, measure) == ("TransAntContinuousGoal", "goals reached")
    assert [(a.label, a.target, a.source) for a in arms] == [("HAT", (13.7, 17.9), (11.0, 19.0)),
                                                           ("Scratch", (6.9, 13.7), ())]
    assert main(["report", str(out)]) == 0
    rep = (out / "report.md").read_text()
    assert "](figures/comparison_skill.png)" in rep
    assert (out / "figures/comparison_skill.png").stat().st_size > 1000
    # without any deterministic evaluation there is no skill figure (the return curves stay)
    out2 = tmp_path / "res2"
    write_experiment(out2, "comparison", [{"panel": "TransAntContinuousGoal", "label": "HAT", "finals": [1.0]}],
                     seeds=1)
    assert main(["report", str(out2)]) == 0
    assert "comparison_skill" not in (out2 / "report.md").read_text()


def test_ablation_tabulates_evaluations_claims_on_task_reward_and_each_variants_pretraining(tmp_path):
    out = tmp_path / "res"
    ev = lambda prog: [_evaluation(p, 900.0, 0.0) for p in prog]  # noqa: E731
    write_experiment(out, "ablation", [
        {"panel": "WalkerHalfSlope", "label": "HAT", "finals": [900.0, 905.0, 910.0], "source": "WalkerTerrain",
         "pretrain_finals": [800.0, 810.0, 820.0], "pretrain_method": "hat",
         "rollouts": {"evaluate": ev((50.0, 52.0, 54.0)), "evaluate-source": ev((30.0, 31.0, 32.0))}},
        {"panel": "WalkerHalfSlope", "label": "HAT w/o DR", "finals": [500.0, 505.0, 510.0],
         "source": "WalkerTerrain", "pretrain_finals": [700.0, 710.0, 720.0], "pretrain_method": "hat",
         "rollouts": {"evaluate": ev((10.0, 11.0, 12.0)), "evaluate-source": ev((20.0, 21.0, 22.0))}},
    ], seeds=3)
    assert main(["report", str(out)]) == 0
    rep = (out / "report.md").read_text()
    assert "| 52.0 [" in row(rep, "| WalkerHalfSlope |", "| HAT |", "goals reached")  # the final policies
    assert "| 21.0 [" in row(rep, "| WalkerTerrain |", "| hat (HAT w/o DR) |")  # that variant's pretraining
    assert "holds | HAT > HAT w/o DR on WalkerHalfSlope in task reward" in rep


def test_learning_curve_figures_leave_out_panels_without_finished_runs(tmp_path, monkeypatch):
    from hatrl.analysis import figures as fg

    out = tmp_path / "res"
    write_experiment(out, "comparison", [
        {"panel": "TransAntContinuousGoal", "label": "HAT", "finals": [1.0, 2.0]},
        {"panel": "WalkerHalfSlope", "label": "HAT", "finals": []},  # planned, nothing finished yet
    ], seeds=2)
    exp = next(e for e in load_results(out) if e.name == "comparison")
    panels = [(p, [s for s in exp.series if s.panel == p]) for p in exp.panels()]
    drawn: list[int] = []
    grid = fg._grid
    monkeypatch.setattr(fg, "_grid", lambda n, *a, **k: (drawn.append(n), grid(n, *a, **k))[1])
    fg.plot_curves(panels, tmp_path / "curves")
    assert drawn == [1]
    fg.plot_curves(panels[1:], tmp_path / "empty")  # nothing finished anywhere: one empty panel, no error
    assert drawn == [1, 1] and (tmp_path / "empty.png").exists()


def test_transfer_range_and_primitive_quality_claim_on_task_reward_and_show_the_source_evaluations(tmp_path):
    out = tmp_path / "res"
    ev = {  # (label, arc) -> task reward per seed; survival 950 everywhere, so the returns order is the finals'
        ("HAT", 1): (30.0, 31.0, 32.0), ("MCP", 1): (40.0, 41.0, 42.0), ("Finetune", 1): (10.0, 11.0, 12.0),
        ("HAT", 4): (20.0, 21.0, 22.0), ("MCP", 4): (1.0, 2.0, 3.0), ("Finetune", 4): (5.0, 6.0, 7.0),
        ("Option-Critic", 1): (0.0, 1.0, 2.0), ("Option-Critic", 4): (24.0, 25.0, 26.0)}
    src = [_evaluation(p, 990.0, 0.0) for p in (4.0, 5.0, 6.0)]
    write_experiment(out, "transfer-range", [
        {"panel": f"AntArc{i}", "label": lab, "x": float(i), "finals": [900.0, 901.0, 902.0],
         "source": "AntArcPretrain", "pretrain_finals": [950.0, 951.0, 952.0],
         "rollouts": {"evaluate": [_evaluation(p, 950.0, 0.0) for p in ev[(lab, i)]], "evaluate-source": src}}
        for i in (1, 4) for lab in ("HAT", "MCP", "Finetune", "Option-Critic")], seeds=3)
    quality = {("HAT", 1000.0): (9.0, 10.0, 11.0), ("MCP", 1000.0): (1.0, 2.0, 3.0),
               ("HAT", 3000.0): (9.0, 10.0, 11.0), ("MCP", 3000.0): (9.5, 10.0, 10.5)}
    write_experiment(out, "primitive-quality", [
        {"panel": "TransAntContinuousGoal", "label": lab, "x": x, "finals": [800.0, 800.0, 800.0],
         "source": "AntContinuousGoal", "pretrain_finals": [900.0, 900.0, 900.0],
         "rollouts": {"evaluate": [_evaluation(p, 950.0, 0.0) for p in quality[(lab, x)]],
                      "evaluate-source": [_evaluation(q * x / 1000.0, 990.0, 0.0) for q in (1.0, 2.0, 3.0)]}}
        for lab in ("HAT", "MCP") for x in (1000.0, 3000.0)], seeds=3)
    assert main(["report", str(out)]) == 0
    rep = (out / "report.md").read_text()
    assert "reversed | HAT > MCP on arc 1 (AntArc1) in task reward" in rep
    assert "holds | HAT > MCP on arc 4 (AntArc4) in task reward" in rep
    assert "holds | HAT > Finetune on arc 4 (AntArc4) in task reward" in rep
    # "HAT stays on top across the range" covers every other method on the farthest arc, not only Finetune
    assert "reversed | HAT > Option-Critic on arc 4 (AntArc4) in task reward" in rep
    assert "HAT > Option-Critic on arc 1" not in rep and "HAT > MCP on arc 1" in rep
    assert "holds | MCP falls below Finetune on arc 4 (AntArc4) in task reward" in rep
    assert "holds | MCP's task reward falls from arc 1 to arc 4" in rep
    # the arc pretraining on its source task: one row per pretraining, not one per arc (four methods)
    assert len([ln for ln in rep.splitlines() if ln.startswith("| AntArcPretrain |")]) == 4
    # primitive quality: the transfer and the stage it starts from, on the x axis of pretraining steps
    assert "holds | HAT > MCP from the least-trained primitives (1k) in task reward" in rep
    assert "inconclusive | HAT > MCP from the most-trained primitives (3k) in task reward" in rep
    r = row(rep, "| AntContinuousGoal |", "| 3000 |", "| mcp (MCP) |")
    assert "| 6.0 [" in r and "| 3/3 |" in r  # the 3k stage on the source task: task reward 3, 6, 9


def _set_versions(out, run_ids, versions):
    import json
    for rid in run_ids:
        f = out / rid / "config.json"
        meta = json.loads(f.read_text())
        meta["versions"] = versions
        f.write_text(json.dumps(meta))


def test_report_states_the_versions_that_made_the_runs_and_says_when_they_differ(tmp_path):
    from hatrl.analysis.report import versions_text

    out = tmp_path / "res"
    write_experiment(out, "comparison", [
        {"panel": "TransAntContinuousGoal", "label": "HAT", "finals": [1.0, 2.0]},
        {"panel": "TransAntContinuousGoal", "label": "MCP", "finals": [1.0, 2.0]},
    ], seeds=2)
    ids = sorted(str(p.parent.relative_to(out)) for p in out.rglob("config.json"))
    a = {"python": "3.11.7", "torch": "2.13.0", "numpy": "2.4.6", "mujoco": "4.0.1", "gymnasium": "1.4.0"}
    assert "4 runs recorded no versions" in versions_text(load_results(out))
    _set_versions(out, ids, a)
    text = versions_text(load_results(out))
    assert text.startswith("Every run (4) was made with") and "mujoco 4.0.1" in text and "torch 2.13.0" in text
    _set_versions(out, ids[:1], {**a, "mujoco": "4.1.0"})
    text = versions_text(load_results(out))
    assert "different versions" in text and "- 3 runs:" in text and "- 1 runs:" in text and "mujoco 4.1.0" in text
    main(["report", str(out)])
    assert "different versions" in (out / "report.md").read_text()


def test_claims_find_their_series_by_method_key_not_by_legend_label(tmp_path):
    """Relabelled series (a legend in another wording) still make every claim: claims name method keys."""
    out = tmp_path / "res"
    write_experiment(out, "comparison", [
        {"panel": "TransAntContinuousGoal", "label": "HAT (ours)", "method": "hat", "finals": HAT},
        {"panel": "TransAntContinuousGoal", "label": "Flat, finetuned", "method": "finetune", "finals": FT},
    ], seeds=3)
    assert main(["report", str(out)]) == 0
    assert "holds | HAT > Flat, finetuned on TransAntContinuousGoal" in (out / "report.md").read_text()


def test_a_claimed_series_the_results_lack_is_listed_as_not_run(tmp_path):
    """transfer-range run without Finetune: its claims stay in the checklist, marked not run, naming the key."""
    out = tmp_path / "res"
    write_experiment(out, "transfer-range", [
        {"panel": f"AntArc{i}", "label": lab, "x": float(i), "finals": [100.0 + i, 101.0 + i, 99.0 + i]}
        for i in (1, 4) for lab in ("HAT", "MCP")], seeds=3)
    write_experiment(out, "trajectories", [
        {"panel": "AntArc3", "label": "HAT", "x": 1000.0, "finals": [1.0, 1.0],
         "rollouts": {"goal": [{"episodes": [], "reached_fraction": 0.0, "min_distance_mean": 4.0}] * 2}}],
        seeds=2)
    assert main(["report", str(out)]) == 0
    rep = (out / "report.md").read_text()
    assert "not run | MCP falls below Finetune on arc 4 (AntArc4) | no Finetune (`finetune`) series" in rep
    assert "inconclusive | HAT > MCP on arc 4" in rep
    assert "not run | HAT gets nearer the arc-3 goal than MCP after 1k transfer steps (min distance) | no MCP " \
           "(`mcp`) series" in rep


def test_a_claim_naming_an_unknown_key_and_an_unknown_experiment_fail_loudly(tmp_path, capsys):
    from hatrl.analysis import report

    with pytest.raises(KeyError, match="'HAT'.*no method has"):
        report._label("HAT")  # a legend label is no key
    out = tmp_path / "res"
    write_experiment(out, "comparision", [{"panel": "P", "label": "HAT", "finals": [1.0, 2.0]}], seeds=2)
    assert main(["report", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no report section: comparision (section 'comparision')" in err and "Experiment(section=" in err, err


def test_every_committed_manifest_names_its_arms_by_their_method_keys():
    """The report finds series by method key, never by label: every arm of every committed manifest records its own
    key (results/quick's ablation, written before its variants had keys, was re-stamped with them by
    tools/restamp_removed_options.py), the key of the method its label names."""
    import json
    from pathlib import Path

    from hatrl.paper import ABLATION_VARIANTS, PAPER_METHODS, VARIANT_METHODS

    specs = {**PAPER_METHODS, **VARIANT_METHODS, **{v.key: v for v in ABLATION_VARIANTS}}
    root = Path(__file__).resolve().parents[2]
    manifests = sorted(root.glob("results/*/experiments/*.json"))
    assert manifests
    for f in manifests:
        for s in json.loads(f.read_text())["series"]:
            assert s["method"] in specs and s["label"].startswith(specs[s["method"]].label), (f, s["label"])
    ablation = json.loads((root / "results/quick/experiments/ablation.json").read_text())["series"]
    assert {s["method"] for s in ablation} == {v.key for v in ABLATION_VARIANTS}


def test_budgets_are_shown_to_three_significant_digits():
    from hatrl.analysis.tables import steps_text as _steps

    assert [_steps(n) for n in (None, 512, 198_656, 999_936, 1_000_000, 1_999_872, 2_500_000)] == \
        ["-", "512", "199k", "1M", "1M", "2M", "2.5M"]


def test_a_scale_with_a_purpose_says_it_above_every_number(tmp_path):
    """The tiny scale's report says first that it checks the pipeline, not the paper; the paper's scales do not."""
    import json

    from hatrl.analysis.report import write_report
    from tests.analysis.synth import write_experiment

    arms = [{"panel": "T", "label": "HAT", "finals": [1.0, 2.0, 3.0]},
            {"panel": "T", "label": "MCP", "finals": [1.0, 1.5, 2.0]}]
    write_experiment(tmp_path, "comparison", arms, seeds=3)
    assert "What this report is" not in write_report(tmp_path).read_text()
    m = tmp_path / "experiments" / "comparison.json"
    manifest = json.loads(m.read_text())
    manifest["scale"].update(name="tiny", purpose="a check of the pipeline, not of the paper")
    m.write_text(json.dumps(manifest))
    text = write_report(tmp_path).read_text()
    assert text.index("> **What this report is:** the `tiny` scale, a check of the pipeline") < text.index("## Scales")


def test_the_tiny_scale_plans_every_experiment_in_small_budgets():
    from hatrl.experiments.scales import SCALES
    from hatrl.experiments.specs import get_experiments

    tiny = SCALES["tiny"]
    assert tiny.purpose and tiny.pretrain_steps <= 4096 and tiny.transfer_steps <= 2048
    names = {e.name for e in get_experiments("all")}
    assert names == {"comparison", "transfer-range", "period", "ablation", "primitive-quality", "trajectories"}
    assert all(tiny.pretrain_steps >= tiny.n_steps and b <= tiny.pretrain_steps for b in tiny.quality_stages)


def test_seeds_that_share_a_pretraining_get_no_verdict_and_the_report_says_why(tmp_path):
    """The demo's case: every seed of a transfer from one pretraining, so its spread is the transfer's alone."""
    out = tmp_path / "res"
    write_experiment(out, "comparison", [
        {"panel": "TransAntContinuousGoal", "label": "HAT", "finals": [100.0, 101.0, 102.0],
         "source": "AntContinuousGoal", "pretrain_finals": [5.0], "shared_pretrain": True},
        {"panel": "TransAntContinuousGoal", "label": "MCP", "finals": [1.0, 2.0, 3.0],
         "source": "AntContinuousGoal", "pretrain_finals": [4.0, 4.0, 4.0]},
    ], seeds=3)
    assert main(["report", str(out)]) == 0
    r = row((out / "report.md").read_text(), "| HAT > MCP on TransAntContinuousGoal |")
    assert "insufficient data" in r and "HAT: 3 seeds from one pretraining, the spread of its transfer alone" in r


def test_the_checklist_lists_every_claim_of_the_paper_the_results_lack_as_not_run(tmp_path):
    """Only the ant pair's comparison here: the comparison's two other target tasks and the five other
    experiments are in the checklist as not run, each with its figure and the command that runs it; an experiment
    with results is not listed again."""
    from hatrl.paper import PAPER_EXPERIMENTS

    out = tmp_path / "res"
    write_experiment(out, "comparison", [
        {"panel": "TransAntContinuousGoal", "label": "HAT", "method": "hat", "finals": HAT},
        {"panel": "TransAntContinuousGoal", "label": "Finetune", "method": "finetune", "finals": FT},
    ], seeds=3)
    write_experiment(out, "period", [
        {"panel": "TransAntContinuousGoal", "label": f"HAT P={p}", "method": "hat", "x": float(p),
         "finals": [100.0, 101.0, 99.0]} for p in (1, 5)], seeds=3)
    assert main(["report", str(out)]) == 0
    rep = (out / "report.md").read_text()
    not_run = [line for line in rep.splitlines() if line.startswith("| ➖ not run |")]
    for task in ("WalkerHalfSlope", "HalfCheetahTerrace"):
        assert any(f"ends highest on every target task: {task} (Fig. 4, `comparison`)" in line
                   and f"--tasks {task}` runs it" in line for line in not_run)
    for name in ("transfer-range", "ablation", "primitive-quality", "trajectories"):
        pe = PAPER_EXPERIMENTS[name]
        assert any(line.startswith(f"| ➖ not run | {pe.claim} ({pe.figure}, `{name}`) |")
                   and f"`hatrl experiment {name} --scale" in line for line in not_run), name
    assert not any("`period`)" in line for line in not_run)  # it has results: its own claims are judged
    assert len(not_run) == 6 and "6 not run" in rep


def test_the_comparison_draws_the_skill_during_training_where_the_runs_logged_it(tmp_path):
    """Runs that log ``episode_skill_mean`` (every run since hatrl logs it) get a skill-curve figure beside the
    return curves; results made before have none, and the report is as it was."""
    from hatrl.analysis.results import load_results

    out = tmp_path / "res"
    write_experiment(out, "comparison", [
        {"panel": "TransAntContinuousGoal", "label": "HAT", "method": "hat", "finals": HAT, "skills": [12, 14, 10]},
        {"panel": "TransAntContinuousGoal", "label": "Finetune", "method": "finetune", "finals": FT},
    ], seeds=3)
    runs = {s.label: list(s.runs.values()) for s in load_results(out)[0].series}
    assert runs["HAT"][0].skills[-1] == 12 and runs["Finetune"][0].skills is None
    assert main(["report", str(out)]) == 0
    rep = (out / "report.md").read_text()
    assert "![The skill during training" in rep and (out / "figures" / "comparison_skill_curves.png").exists()
    old = tmp_path / "old"
    write_experiment(old, "comparison", [
        {"panel": "TransAntContinuousGoal", "label": "HAT", "method": "hat", "finals": HAT}], seeds=3)
    assert main(["report", str(old)]) == 0
    assert "The skill during training" not in (old / "report.md").read_text()


def test_a_directory_of_other_experiments_lists_no_claim_of_the_paper_as_not_run(tmp_path):
    """The demo's results (its own experiment, rendered as the comparison at its own scale): no paper experiment
    is missing from a directory that is no reproduction of them, and no command names a scale that is none."""
    import shutil
    from pathlib import Path

    demo = tmp_path / "demo"
    shutil.copytree(Path(__file__).resolve().parents[2] / "results" / "demo", demo)
    assert main(["report", str(demo)]) == 0
    rep = (demo / "report.md").read_text()
    assert "➖ not run" not in rep and ", 0 not run" in rep
