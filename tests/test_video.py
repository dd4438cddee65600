"""`hatrl evaluate --video`: the video decodes with the frames and size asked for; clear errors, nothing lost."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from hatrl.cli import main
from hatrl.train import train
from tests.conftest import tiny_config

pytest.importorskip("imageio")


@pytest.fixture(scope="module")
def ant_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("video") / "run"
    train(tiny_config("hatrl/AntContinuousGoal-v0", total_steps=64), d, progress=False)
    return d


@pytest.mark.parametrize("name,size", [("clip.gif", (96, 64)), ("clip.mp4", (128, 96))])
def test_video_decodes_with_the_expected_frames_and_size(ant_run, tmp_path, capsys, name, size):
    import imageio.v2 as imageio

    if name.endswith(".mp4"):
        pytest.importorskip("imageio_ffmpeg")
    out = tmp_path / name
    code = main(["evaluate", str(ant_run), "--episodes", "1", "--video", str(out), "--video-steps", "6",
                 "--video-episodes", "2", "--video-size", f"{size[0]}x{size[1]}"])
    assert code == 0, capsys.readouterr().err
    frames = imageio.mimread(out) if name.endswith(".gif") else [f for f in imageio.get_reader(out)]
    # two episodes cut at 6 steps: a frame of the state before each step, 6 each (an ant does not fall in 6)
    assert len(frames) == 12
    assert all(f.shape[:2] == (size[1], size[0]) for f in frames)
    assert frames[0].std() > 5  # a rendered scene, not a blank frame
    assert "wrote" in capsys.readouterr().out and (ant_run / "eval.json").exists()


def test_an_evaluation_cut_from_its_kth_episode_runs_the_ones_before_whole(ant_run):
    """``run_episodes(cut_from=k)``: the episodes before the k-th run whole, so the k-th starts where it starts in
    the uncut evaluation (what a video of an evaluation's median episode relies on), and only it is cut."""
    from hatrl.evaluation import run_episodes
    from hatrl.runs import load_checkpoint, read_config
    from hatrl.train import build

    def steps(**kw):
        engine, envs = build(read_config(ant_run), n_envs=1, vector="sync")
        st = load_checkpoint(ant_run)["engine"]
        engine.policy.load_state_dict(st["policy"])
        engine.obs_norm.load_state_dict(st["obs_norm"])
        seen = []
        res = run_episodes(engine, envs, 2, 3, True, on_step=lambda e, t, r, info, end: seen.append((e, t, r)),
                           **kw)
        envs.close()
        return res, seen

    whole, seen_whole = steps()
    cut, seen_cut = steps(max_steps=6, cut_from=1)
    first = [x for x in seen_whole if x[0] == 0]
    assert len(first) > 6 and [x for x in seen_cut if x[0] == 0] == first  # episode 1 whole, step for step
    assert cut["returns"][0] == whole["returns"][0]
    assert [x for x in seen_cut if x[0] == 1] == [x for x in seen_whole if x[0] == 1][:7]  # episode 2: its start
    # cut everywhere (the default cut_from 0): the first episode stops at 6 steps and the second starts elsewhere
    early, seen_early = steps(max_steps=6)
    assert [x for x in seen_early if x[0] == 0] == first[:7]


def test_the_video_of_the_kth_episode_is_that_episode_of_the_evaluation(ant_run, tmp_path, capsys):
    import imageio.v2 as imageio

    args = ["evaluate", str(ant_run), "--episodes", "1", "--video-steps", "4", "--video-size", "64x48"]
    assert main([*args, "--video", str(tmp_path / "k2.gif"), "--video-first-episode", "2"]) == 0
    assert main([*args, "--video", str(tmp_path / "k1.gif")]) == 0
    k2, k1 = imageio.mimread(tmp_path / "k2.gif"), imageio.mimread(tmp_path / "k1.gif")
    assert len(k2) == len(k1) == 4  # one episode, cut at 4 steps, not the whole first one
    assert any((a != b).any() for a, b in zip(k1, k2, strict=True))  # another episode (its label, its start)
    capsys.readouterr()
    assert main([*args, "--video", str(tmp_path / "k0.gif"), "--video-first-episode", "0"]) == 2
    assert "--video-first-episode 0: episodes count from 1" in capsys.readouterr().err
    assert not (tmp_path / "k0.gif").exists()


def test_bad_video_arguments_fail_before_the_evaluation(ant_run, tmp_path, capsys):
    assert main(["evaluate", str(ant_run), "--video", str(tmp_path / "clip.avi")]) == 2
    assert "name the file .mp4 or .gif" in capsys.readouterr().err
    assert main(["evaluate", str(ant_run), "--episodes", "1", "--video", str(tmp_path / "c.gif"),
                 "--video-size", "big"]) == 2
    assert "WIDTHxHEIGHT" in capsys.readouterr().err
    assert not (tmp_path / "clip.avi").exists() and not (tmp_path / "c.gif").exists()
    (ant_run / "eval.json").unlink(missing_ok=True)
    assert main(["evaluate", str(ant_run), "--episodes", "1", "--video-steps", "5", "--shadows"]) == 2
    assert "--video-steps, --shadows set the video: add --video PATH" in capsys.readouterr().err
    assert not (ant_run / "eval.json").exists()  # refused before the evaluation


def test_without_imageio_one_clear_error_before_the_evaluation(ant_run, tmp_path, capsys, monkeypatch):
    import importlib.util

    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "imageio" else
                        find_spec(name, *a))
    (ant_run / "eval.json").unlink(missing_ok=True)
    assert main(["evaluate", str(ant_run), "--episodes", "1", "--video", str(tmp_path / "c.gif")]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "pip install 'hatrl[video]'" in err[0]
    assert not (ant_run / "eval.json").exists() and not (tmp_path / "c.gif").exists()


def test_without_a_renderer_one_clear_error_and_the_evaluation_is_kept(ant_run, tmp_path):
    out = tmp_path / "clip.gif"
    (ant_run / "eval.json").unlink(missing_ok=True)
    env = {**os.environ, "MUJOCO_GL": "osmesa", "PYOPENGL_PLATFORM": "osmesa"}  # OSMesa is not installed here
    proc = subprocess.run([sys.executable, "-m", "hatrl.cli", "evaluate", str(ant_run), "--episodes", "1",
                           "--video", str(out)], capture_output=True, text=True, env=env, timeout=300)
    if proc.returncode == 0:
        pytest.skip("this machine has OSMesa: no failing renderer to test with")
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "MUJOCO_GL=egl" in lines[0], proc.stderr
    assert (ant_run / "eval.json").exists() and not out.exists()


def test_the_camera_follows_the_robot():
    import gymnasium as gym

    from hatrl.video import _render

    os.environ.setdefault("MUJOCO_GL", "egl")
    env = gym.make("hatrl/AntContinuousGoal-v0", render_mode="rgb_array", width=32, height=32)
    env.reset(seed=0)
    u = env.unwrapped
    qpos = u.data.qpos.copy()
    qpos[:2] += (7.0, -3.0)  # the ant far from where the camera started
    u.set_state(qpos, u.data.qvel)
    _render(env, u, "ant", first=True, shadows=False)
    viewer = u.mujoco_renderer._get_viewer("rgb_array")
    assert viewer.cam.lookat[:2] == pytest.approx(u.data.xpos[1][:2])
    env.close()


def test_an_interrupted_rendering_keeps_the_old_video_and_leaves_no_temporary_file(ant_run, tmp_path, monkeypatch):
    import hatrl.video

    out = tmp_path / "clip.gif"
    out.write_bytes(b"the user's old video")
    calls = {"n": 0}
    overlay = hatrl.video._overlay

    def ctrl_c_at_the_third_frame(*a):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return overlay(*a)

    monkeypatch.setattr(hatrl.video, "_overlay", ctrl_c_at_the_third_frame)
    with pytest.raises(KeyboardInterrupt):
        hatrl.video.record_video(ant_run, out, max_steps=6, width=64, height=48)
    assert out.read_bytes() == b"the user's old video" and sorted(p.name for p in tmp_path.iterdir()) == ["clip.gif"]
    monkeypatch.setattr(hatrl.video, "_overlay", overlay)
    assert hatrl.video.record_video(ant_run, out, max_steps=6, width=64, height=48)["frames"] == 6
    assert out.read_bytes()[:3] == b"GIF"


def test_sigkill_mid_render_leaves_no_truncated_video_under_the_final_name(ant_run, tmp_path):
    """The video is written under a temporary name and renamed when complete; the next rendering removes what a
    killed one left."""
    import signal
    import time

    pytest.importorskip("imageio_ffmpeg")
    out = tmp_path / "clip.mp4"
    out.write_bytes(b"old")
    proc = subprocess.Popen([sys.executable, "-m", "hatrl.cli", "evaluate", str(ant_run), "--episodes", "1",
                             "--video", str(out), "--video-steps", "100000", "--video-size", "64x48"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.time() + 300  # bounds a hang only: the condition is the temporary video growing
        while not any(f.stat().st_size > 0 for f in tmp_path.glob(".tmp-*-clip.mp4")):
            assert proc.poll() is None and time.time() < deadline, "the rendering never started writing"
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert out.read_bytes() == b"old" and list(tmp_path.glob(".tmp-*-clip.mp4"))
    assert main(["evaluate", str(ant_run), "--episodes", "1", "--video", str(out), "--video-steps", "3",
                 "--video-size", "64x48"]) == 0
    assert out.read_bytes() != b"old" and not list(tmp_path.glob(".tmp-*"))


@pytest.mark.parametrize("method,task,measure", [
    ("hat", "hatrl/TransAntContinuousGoal-v0", "goals 12"),
    ("option-critic", "hatrl/HalfCheetahTerrace-v0", "-123.4 m, obstacles 4"),
    ("finetune", "hatrl/WalkerHalfSlope-v0", "123.4 m, obstacles 14"),
])
def test_the_overlay_is_legible_and_whole_at_the_committed_clip_size(method, task, measure):
    from PIL import Image, ImageDraw

    from hatrl.analysis.clips import CLIP_SIZE
    from hatrl.video import MIN_TEXT_PX, OVERLAY_PAD, _font, overlay_layout, overlay_lines

    lines = overlay_lines(method, task, 9, 10, 0, 1000, -1234.5, measure)
    px, drawn = overlay_layout(CLIP_SIZE, lines)
    assert px >= MIN_TEXT_PX >= 12 and drawn == lines  # nothing cut
    draw = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    assert all(draw.textlength(t, font=_font(px)) <= CLIP_SIZE[0] - 2 * OVERLAY_PAD for t in drawn)
    assert overlay_layout((480, 360), lines)[0] == 24  # larger videos, larger text
    small, cut = overlay_layout((96, 64), lines)  # too small to fit: cut with an ellipsis, never past the edge
    assert small == MIN_TEXT_PX and all(t.endswith("…") for t in cut if t not in lines)
    assert all(draw.textlength(t, font=_font(small)) <= 96 - 2 * OVERLAY_PAD for t in cut)
