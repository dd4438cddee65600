"""`hatrl report --clips`: each arm's best and median seed picked by the report's measure, rendered into GIFs that
decode with the frames and size asked for, linked from report.md; cached by mtime; nothing lost without a renderer."""

from __future__ import annotations

import json
import math
import os
import re
import shutil

import pytest
from synth import write_experiment

from hatrl.analysis.clips import CLIP_FPS, median_episode, pick_seeds, seed_measure
from hatrl.analysis.results import load_results
from hatrl.cli import main
from tests.conftest import tiny_config

pytest.importorskip("imageio")

STEPS, W, H = 9, 48, 36
CLIP_ARGS = ["--clips", "--clip-steps", str(STEPS), "--clip-size", f"{W}x{H}", "--quiet"]
PANEL = "AntContinuousGoal"
GOALS = {"HAT": [0.4, 1.2, 0.8], "MCP": [0.2, 0.2]}
"""Goals reached per seed in each arm's (synthetic) evaluation: HAT's best is seed 1, its median seed 2; MCP's
two seeds tie, the lower seed is the best and the other the median."""
RETURNS = {("HAT", 2): [5.0, 1.0, 3.0]}
"""Episode returns of an evaluation (the others list none): HAT seed 2's median episode is its third."""


# ------------------------------------------------------------------------------------------------ the picks

def test_pick_seeds_odd_even_one_and_nan():
    assert pick_seeds({0: 1.0, 1: 5.0, 2: 3.0}) == (1, 2)
    assert pick_seeds({0: 1.0, 1: 5.0, 2: 3.0, 3: 4.0}) == (1, 2)  # ranked 1, 3, 2, 0: the worse middle one
    assert pick_seeds({7: 2.0, 3: 1.0}) == (7, 3)  # two seeds: two different clips
    assert pick_seeds({4: 1.0}) == (4, 4)
    assert pick_seeds({0: math.nan, 1: 0.0, 2: -1.0}) == (1, 2)  # NaN ranks last, not first
    with pytest.raises(ValueError):
        pick_seeds({})


def test_pick_seeds_breaks_ties_by_the_tiebreak_then_by_the_lower_seed():
    goals = {0: 1.0, 1: 1.0, 2: 1.0, 3: 0.0}
    assert pick_seeds(goals) == (0, 2)  # all tied at the top: seed order
    assert pick_seeds(goals, {0: 10.0, 1: 30.0, 2: 20.0, 3: 99.0}) == (1, 0)  # ranked 1, 2, 0, 3
    assert pick_seeds(goals, {0: 10.0, 1: math.nan, 2: 10.0, 3: 0.0}) == (0, 1)  # ranked 0, 2, 1, 3
    # the order the seeds come in does not matter
    assert pick_seeds(dict(reversed(list(goals.items())))) == (0, 2)


def _ev(goals: float, returns: list[float] | None = None) -> dict:
    return {"return_mean": 100.0, "episodes": 5, "length_mean": 1000.0,
            "reward_terms_mean": {"reward_progress": 1.0, "reward_survive": 99.0},
            "info_at_end_mean": {"goals_reached": goals}, **({"returns": returns} if returns else {})}


def test_the_median_episode_by_return_is_the_worse_middle_one_and_the_first_without_returns():
    assert median_episode({"returns": [936.0, 2448.0, 2041.0, 2486.0, 2321.0, 2164.0, 2356.0, 2285.0, 2641.0,
                                       2665.0]}) == 4  # ranked 9 8 3 1 6 4 7 5 2 0: rank 5 is 2321 (episode 5)
    assert median_episode({"returns": [1.0, 3.0, 2.0]}) == 2
    assert median_episode({"returns": [2.0, 2.0, 1.0, 2.0]}) == 3  # ties: the earlier episode ranks first
    assert median_episode({"returns": [7.0]}) == 0
    assert median_episode({"returns": []}) == 0 and median_episode({}) == 0 and median_episode(None) == 0


def test_seeds_are_ranked_by_the_progress_measure_where_every_seed_has_it_else_by_the_final_return(tmp_path):
    write_experiment(tmp_path, "comparison", [
        {"panel": PANEL, "label": "HAT", "finals": [900.0, 500.0, 700.0],
         "rollouts": {"evaluate": [_ev(0.5), _ev(2.0), _ev(0.5)]}},
        {"panel": PANEL, "label": "MCP", "finals": [900.0, 500.0, 700.0],
         "rollouts": {"evaluate": [_ev(0.5), _ev(2.0)]}},  # seed 2 has no evaluation: final return
    ], seeds=3)
    hat, mcp = load_results(tmp_path)[0].series
    label, values, tiebreak = seed_measure(hat)
    assert label == "goals reached" and values == {0: 0.5, 1: 2.0, 2: 0.5} and tiebreak[0] == pytest.approx(900.0)
    assert pick_seeds(values, tiebreak) == (1, 0)  # 0 and 2 tie on goals; 0's higher return ranks it 2nd of 3
    label, values, _ = seed_measure(mcp)
    assert label == "final return" and pick_seeds(values) == (0, 2)


# ------------------------------------------------------------------------------------------------ rendered

def _manifest(out, runs: dict[str, list[str]]) -> None:
    series = []
    for label, ids in runs.items():
        seeds = {}
        for s, rid in enumerate(ids):
            jid = f"rollouts/evaluate/{rid}"
            (out / jid).mkdir(parents=True)
            (out / jid / "rollout.json").write_text(json.dumps(_ev(GOALS[label][s], RETURNS.get((label, s)))))
            seeds[str(s)] = {"run": rid, "pretrain": None, "rollouts": {"evaluate": jid}}
        series.append({"panel": PANEL, "label": label, "method": label.lower(), "target": PANEL, "x": None,
                       "seeds": seeds})
    (out / "experiments").mkdir()
    (out / "experiments" / "comparison.json").write_text(json.dumps({
        "experiment": "comparison", "figure": "Fig. 4", "title": "comparison", "description": "tiny",
        "scale": {"name": "tiny", "seeds": 3}, "series": series}))


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """A results directory of two arms on the ant, HAT with 3 seeds and MCP with 2, each a real finished run (one
    tiny training, copied) with a checkpoint; no clips yet."""
    from hatrl.train import train

    out = tmp_path_factory.mktemp("clips") / "res"
    base = out / "runs" / "base"
    train(tiny_config(f"hatrl/{PANEL}-v0", total_steps=64), base, progress=False)
    runs = {label: [f"runs/{label.lower()}/seed{s}" for s in range(len(g))] for label, g in GOALS.items()}
    for ids in runs.values():
        for rid in ids:
            shutil.copytree(base, out / rid)
    shutil.rmtree(base)
    _manifest(out, runs)
    return out


@pytest.fixture(scope="module")
def rendered(results, tmp_path_factory):
    """``results`` after one ``hatrl report --clips`` (a copy: each test copies it again to change it)."""
    out = tmp_path_factory.mktemp("rendered") / "res"
    shutil.copytree(results, out)
    assert main(["report", str(out), *CLIP_ARGS]) == 0
    return out


def _copy(src, tmp_path):
    shutil.copytree(src, tmp_path / "res")  # copy2: the mtimes come along
    return tmp_path / "res"


def _gifs(out):
    return sorted(p.relative_to(out).as_posix() for p in (out / "clips").rglob("*.gif"))


EXPECTED = [f"clips/comparison/{PANEL}/{name}.gif" for name in
            ("hat_best_seed1", "hat_median_seed2", "mcp_best_seed0", "mcp_median_seed1")]


def test_clips_of_the_best_and_median_seeds_decode_and_are_linked_from_the_report(rendered):
    import imageio.v2 as imageio

    assert _gifs(rendered) == EXPECTED
    for rel in EXPECTED:
        frames = imageio.mimread(rendered / rel)
        # the ant's 20 steps per second at 7 frames per second or fewer: every 3rd step, ~150 ms each (real time)
        assert CLIP_FPS == 7 and len(frames) == STEPS // 3 and all(f.shape[:2] == (H, W) for f in frames)
        assert imageio.get_reader(rendered / rel).get_meta_data()["duration"] == pytest.approx(150, abs=10)
        assert frames[0].std() > 5  # a rendered scene, not a blank frame
        assert (rendered / rel).stat().st_size < 1_000_000
    rep = (rendered / "report.md").read_text()
    clips = rep.split("### Clips")[1]
    links = re.findall(r"!\[([^\]]+)\]\(([^)]+\.gif)\)", clips)
    assert [path for _, path in links] == EXPECTED  # relative to report.md, which sits in the results directory
    assert links[0][0] == "HAT, best: seed 1, goals reached 1.20; episode 1"
    assert "*HAT, median: seed 2, goals reached 0.80; episode 3*" in clips  # its median episode by return
    assert "*MCP, median: seed 1, goals reached 0.20; episode 1*" in clips
    assert "by goals reached" in clips and f"first {STEPS} steps of the seed's median evaluation episode" in clips
    index = json.loads((rendered / "clips" / "index.json").read_text())
    assert index[EXPECTED[1]]["episode"] == 2 and index[EXPECTED[0]]["episode"] == 0
    assert rep.index("### Clips") > rep.index("| method | mean |")  # in the experiment's section, after its tables


def test_a_second_report_keeps_the_clips_and_renders_only_what_a_newer_checkpoint_changed(rendered, tmp_path,
                                                                                         monkeypatch):
    import hatrl.video

    out = _copy(rendered, tmp_path)
    calls = []
    record = hatrl.video.record_video
    monkeypatch.setattr(hatrl.video, "record_video", lambda run, path, **kw: (calls.append(run), record(
        run, path, **kw))[1])
    before = {rel: (out / rel).stat().st_mtime_ns for rel in EXPECTED}
    assert main(["report", str(out), *CLIP_ARGS]) == 0
    assert calls == [] and {rel: (out / rel).stat().st_mtime_ns for rel in EXPECTED} == before
    ckpt = out / "runs" / "hat" / "seed2" / "checkpoint.pt"
    later = (out / EXPECTED[1]).stat().st_mtime + 10
    os.utime(ckpt, (later, later))  # the run was trained on after its clip was made
    assert main(["report", str(out), *CLIP_ARGS]) == 0
    assert calls == [out / "runs" / "hat" / "seed2"] and _gifs(out) == EXPECTED
    # the seed's evaluation was rerun and its median episode is another: that clip again, of the new episode
    os.utime(ckpt, (later - 3600, later - 3600))  # (back to before its clip, which the mtimes would redo again)
    firsts = []
    monkeypatch.setattr(hatrl.video, "record_video", lambda run, path, **kw: (calls.append(run), firsts.append(
        kw["first_episode"]), record(run, path, **kw))[2])
    ro = out / "rollouts" / "evaluate" / "runs" / "hat" / "seed0" / "rollout.json"
    ro.write_text(json.dumps(_ev(GOALS["HAT"][0], [1.0, 2.0])))
    calls.clear()
    assert main(["report", str(out), *CLIP_ARGS]) == 0
    assert calls == [] and firsts == []  # seed 0 is neither the best nor the median: no clip of it
    ro = out / "rollouts" / "evaluate" / "runs" / "hat" / "seed2" / "rollout.json"
    ro.write_text(json.dumps(_ev(GOALS["HAT"][2], [1.0, 2.0])))  # median episode now the first (worse middle)
    assert main(["report", str(out), *CLIP_ARGS]) == 0
    assert calls == [out / "runs" / "hat" / "seed2"] and firsts == [0]
    # other settings: every clip again (not rendered here: only counted)
    calls.clear()
    monkeypatch.setattr(hatrl.video, "record_video", lambda run, path, **kw: (calls.append(run), path.write_bytes(
        b"GIF89a"))[0])
    assert main(["report", str(out), "--clips", "--clip-steps", "3", "--clip-size", f"{W}x{H}", "--quiet"]) == 0
    assert len(calls) == len(EXPECTED)


def test_a_run_without_a_checkpoint_is_listed_as_not_rendered(rendered, tmp_path):
    out = _copy(rendered, tmp_path)
    (out / "runs" / "mcp" / "seed1" / "checkpoint.pt").unlink()  # as results exported without checkpoints...
    (out / EXPECTED[3]).unlink()  # ... and without the clip: nothing to show
    assert main(["report", str(out), *CLIP_ARGS]) == 0
    assert _gifs(out) == [p for p in EXPECTED if "mcp_median" not in p]
    rep = (out / "report.md").read_text()
    assert "not rendered (no checkpoint)" in rep
    assert "- MCP on AntContinuousGoal, median (seed 1): its run directory `runs/mcp/seed1` has no checkpoint" in rep


def test_without_a_renderer_one_clear_error_and_the_report_is_written(results, tmp_path, monkeypatch, capsys):
    import hatrl.video

    def no_gl(*a, **kw):
        raise RuntimeError("gladLoadGL error")  # what MuJoCo raises without an OpenGL context

    monkeypatch.setattr(hatrl.video, "_render", no_gl)
    out = _copy(results, tmp_path)
    assert main(["report", str(out), *CLIP_ARGS]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "MUJOCO_GL=egl" in err[0] and "report.md is written, without the clips" in err[0]
    rep = (out / "report.md").read_text()
    assert "| method | mean |" in rep and re.search(r"\]\(figures/[^)]+\.png\)", rep)  # the rest of the report
    assert "**The clips could not be rendered**: MuJoCo could not render" in rep
    assert not (out / "clips").exists()  # nothing rendered: no empty clips/ left behind


def test_an_interrupted_rendering_leaves_no_partial_clip_and_the_report_without_clips(results, tmp_path,
                                                                                     monkeypatch, capsys):
    import hatrl.video

    frames = []
    render = hatrl.video._render

    def interrupted(*a, **kw):
        frames.append(1)
        if len(frames) == 3:
            raise KeyboardInterrupt
        return render(*a, **kw)

    monkeypatch.setattr(hatrl.video, "_render", interrupted)
    out = _copy(results, tmp_path)
    assert main(["report", str(out), *CLIP_ARGS]) == 130
    assert capsys.readouterr().err.strip() == \
        "hatrl: interrupted; rerun the same command (the clips rendered so far are kept)"
    assert not (out / "clips").exists()  # interrupted in the first clip: nothing kept, no partial GIF
    rep = (out / "report.md").read_text()
    assert "| method | mean |" in rep and "### Clips" not in rep


def test_bad_clip_arguments_fail_before_anything_is_written(results, tmp_path, capsys):
    out = _copy(results, tmp_path)
    assert main(["report", str(out), "--clips", "--clip-size", "big"]) == 2
    assert "--clip-size 'big'" in capsys.readouterr().err
    assert main(["report", str(out), "--clips", "--clip-steps", "0"]) == 2
    assert "at least 1 step" in capsys.readouterr().err
    assert main(["report", str(out), "--clip-steps", "50"]) == 2
    assert "add --clips" in capsys.readouterr().err
    assert not (out / "report.md").exists() and not (out / "clips").exists()


def test_export_leaves_out_the_clip_of_a_rendering_killed_midway(rendered, tmp_path):
    from hatrl.experiments.suite import export_results

    out = _copy(rendered, tmp_path)
    killed = out / "clips" / "comparison" / PANEL / ".tmp-hat_best_seed1.gif"  # what a hard kill leaves
    killed.write_bytes(b"GIF89a partial")
    export_results(out, tmp_path / "exported")
    assert _gifs(tmp_path / "exported") == EXPECTED
    assert not list((tmp_path / "exported").rglob(".tmp-*"))
    # a clip of an earlier pick, exported before and since removed by the report: gone from the export too
    old = tmp_path / "exported" / "clips" / "comparison" / PANEL / "hat_median_seed0.gif"
    old.write_bytes(b"GIF89a")
    (tmp_path / "exported" / "NOTES.md").write_text("kept")
    export_results(out, tmp_path / "exported")
    assert _gifs(tmp_path / "exported") == EXPECTED and (tmp_path / "exported" / "NOTES.md").exists()


def test_a_report_without_clips_shows_the_clips_as_rendered_and_renders_nothing(rendered, tmp_path, monkeypatch):
    """``hatrl report DIR`` (a fresh clone's rebuild) keeps the clips section that ``--clips`` wrote, rendering and
    removing nothing; a clip it lacks is listed as not rendered yet; with no clip there is no section."""
    import hatrl.video

    out = _copy(rendered, tmp_path)
    section = (out / "report.md").read_text().split("### Clips")[1]
    monkeypatch.setattr(hatrl.video, "record_video", lambda *a, **kw: pytest.fail("rendered without --clips"))
    for f in (out / "clips").rglob("*"):  # a clone: every file as new as the checkout, checkpoints too
        os.utime(f, (1, 1))
    assert main(["report", str(out), "--quiet"]) == 0
    assert (out / "report.md").read_text().split("### Clips")[1] == section and _gifs(out) == EXPECTED
    (out / EXPECTED[0]).unlink()
    assert main(["report", str(out), "--quiet"]) == 0
    rep = (out / "report.md").read_text()
    assert "- HAT on AntContinuousGoal, best (seed 1): not rendered yet: `hatrl report --clips` renders it" in rep
    assert EXPECTED[1] in rep and EXPECTED[0] not in rep.split("Not rendered:")[0]
    for rel in EXPECTED[1:]:
        (out / rel).unlink()
    assert main(["report", str(out), "--quiet"]) == 0
    assert "### Clips" not in (out / "report.md").read_text()
