"""The `hatrl` command end to end, and one clear error (non-zero exit, nothing lost) per user mistake."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from hatrl.cli import main
from hatrl.runs import load_checkpoint

TINY = ["--n-steps", "64", "--n-epochs", "2", "--minibatch-size", "32", "--checkpoint-every", "1", "--quiet"]


def run_cli(args, capsys):
    code = main([str(a) for a in args])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _train(out, capsys, *extra, task="InvertedPendulum-v5", steps=256):
    return run_cli(["train", "--task", task, "--steps", steps, "--out", out, *TINY, *extra], capsys)


def test_train_and_evaluate_end_to_end(tmp_path, capsys):
    code, out, err = _train(tmp_path / "run", capsys, "--tensorboard", "true")
    assert code == 0, err
    run = tmp_path / "run"
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["config"]["task"] == "InvertedPendulum-v5" and cfg["hatrl_version"]
    assert "git_commit" in cfg
    lines = (run / "progress.csv").read_text().splitlines()
    header = lines[0].split(",")
    for col in ["env_steps", "episodes", "episode_return_mean", "episode_length_mean", "policy_loss",
                "value_loss", "entropy", "approx_kl", "clip_fraction", "sps", "lr"]:
        assert col in header, col
    assert len(lines) == 1 + 4
    assert list(run.glob("events.out.tfevents.*"))
    ck = load_checkpoint(run)
    assert {"policy", "optimizer", "obs_norm", "rew_scaler", "rng", "envs", "counters"} <= set(ck["engine"])
    code, out, err = run_cli(["evaluate", run, "--episodes", "2", "--seed", "1"], capsys)
    assert code == 0, err
    ev = json.loads((run / "eval.json").read_text())
    assert ev["episodes"] == 2 and len(ev["returns"]) == 2 and "±" in out


def test_evaluate_reports_the_tasks_reward_terms_and_final_info(tmp_path, capsys):
    run = tmp_path / "run"
    code, _, err = _train(run, capsys, task="hatrl_test/InfoCounter-v0", steps=128)
    assert code == 0, err
    code, out, err = run_cli(["evaluate", run, "--episodes", "3"], capsys)
    assert code == 0, err
    ev = json.loads((run / "eval.json").read_text())
    # 5-step episodes (TimeLimit): the terms summed per episode, the step count read at the last step
    assert ev["reward_terms_mean"] == {"reward_a": 3.75, "reward_b": 1.25}
    assert ev["info_at_end_mean"] == {"t": 5.0} and ev["returns"] == [5.0, 5.0, 5.0]
    assert "reward_a 3.75" in out and "t 5" in out


@pytest.mark.parametrize("args,message", [
    (["--task", "InvertedPendulm-v5"], "Did you mean: InvertedPendulum-v5"),
    (["--task", "InvertedPendulum-v5", "--minibatch-size", "1000"], "larger than the rollout"),
    (["--task", "InvertedPendulum-v5", "--steps", "-5"], "--steps must be > 0"),
    (["--task", "InvertedPendulum-v5", "--lr", "0"], "--lr must be > 0"),
    (["--task", "InvertedPendulum-v5", "--gamma", "1.5"], "--gamma must lie in [0, 1]"),
    (["--task", "InvertedPendulum-v5", "--method", "nope"], "unknown --method 'nope'"),
    (["--task", "InvertedPendulum-v5", "--env-kwargs", '{"bogus": 1}'], "bad --env-kwargs"),
    (["--task", "CartPole-v1"], "Box (continuous) action space"),
])
def test_bad_train_input_is_one_clear_error(tmp_path, capsys, args, message):
    out = tmp_path / "run"
    code, _, err = run_cli(["train", *args, "--out", out, "--quiet", "--n-steps", "64", "--steps", "256"][:]
                           if "--steps" not in args else ["train", *args, "--out", out, "--quiet"], capsys)
    assert code == 2
    assert message in err, err
    assert "Traceback" not in err and err.count("\n") == 1
    assert not (out / "config.json").exists()


def test_existing_run_is_never_overwritten(tmp_path, capsys):
    run = tmp_path / "run"
    assert _train(run, capsys)[0] == 0
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    code, _, err = _train(run, capsys)
    assert code == 2 and "already holds a run; pass --resume" in err
    assert before == {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    other = tmp_path / "notempty"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    code, _, err = _train(other, capsys)
    assert code == 2 and "not an empty directory" in err
    assert (other / "keep.txt").read_text() == "mine"


def test_resume_with_a_different_config_is_refused(tmp_path, capsys):
    run = tmp_path / "run"
    assert _train(run, capsys)[0] == 0
    code, _, err = _train(run, capsys, "--resume", "--lr", "0.001")
    assert code == 2 and "ppo.lr" in err and "differs" in err


def test_resume_of_a_finished_run_is_a_no_op(tmp_path, capsys):
    run = tmp_path / "run"
    assert _train(run, capsys)[0] == 0
    ck = (run / "checkpoint.pt").read_bytes()
    code, _, err = _train(run, capsys, "--resume")
    assert code == 0 and "already complete" in err
    assert (run / "checkpoint.pt").read_bytes() == ck


def test_resume_with_more_steps_extends_the_run_as_if_planned_so(tmp_path, capsys):
    """A finished run resumed with a larger --steps continues to it, bit-exactly as a run planned for it from the
    start; config.json records the extension. Shortening, and extending an annealed learning rate, are refused
    and leave the run as it was."""
    short, full = tmp_path / "short", tmp_path / "full"
    assert _train(short, capsys, steps=256)[0] == 0
    assert _train(short, capsys, "--resume", steps=512)[0] == 0
    assert _train(full, capsys, steps=512)[0] == 0
    a, b = _state(full), _state(short)
    for k in a:
        assert torch.equal(a[k], b[k]), k
    rows = lambda r: (r / "progress.csv").read_text().splitlines()  # noqa: E731
    assert len(rows(short)) == len(rows(full))
    meta = json.loads((short / "config.json").read_text())
    assert meta["config"]["total_steps"] == 512
    assert [(e["from_steps"], e["to_steps"]) for e in meta["extended"]] == [(256, 512)]
    before = (short / "config.json").read_text(), (short / "checkpoint.pt").read_bytes()
    code, _, err = _train(short, capsys, "--resume", steps=256)
    assert code == 2 and "not shortened" in err
    assert ((short / "config.json").read_text(), (short / "checkpoint.pt").read_bytes()) == before
    annealed = tmp_path / "annealed"
    assert _train(annealed, capsys, "--anneal-lr", "true")[0] == 0
    code, _, err = _train(annealed, capsys, "--anneal-lr", "true", "--resume", steps=512)
    assert code == 2 and "anneals its learning rate" in err
    assert json.loads((annealed / "config.json").read_text())["config"]["total_steps"] == 256


@pytest.mark.parametrize("damage", ["truncate", "garbage"])
def test_corrupt_checkpoint_is_a_clear_error(tmp_path, capsys, damage):
    run = tmp_path / "run"
    assert _train(run, capsys)[0] == 0
    f = run / "checkpoint.pt"
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2] if damage == "truncate" else b"not a checkpoint at all")
    for args in (["evaluate", run], ["train", "--task", "InvertedPendulum-v5", "--steps", 256, "--out", run, *TINY,
                                     "--resume"]):
        code, _, err = run_cli(args, capsys)
        assert code == 2 and "truncated or corrupt" in err, err


def test_evaluate_bad_inputs(tmp_path, capsys):
    code, _, err = run_cli(["evaluate", tmp_path], capsys)
    assert code == 2 and "not a hatrl run directory" in err
    run = tmp_path / "run"
    assert _train(run, capsys)[0] == 0
    code, _, err = run_cli(["evaluate", run, "--episodes", "0"], capsys)
    assert code == 2 and "--episodes must be >= 1" in err


def test_non_finite_training_exits_3_with_the_quantity(tmp_path, capsys):
    import tests.conftest  # noqa: F401  (registers the toy envs)

    code, _, err = run_cli(["train", "--task", "hatrl_test/Counter-v0", "--env-kwargs", '{"nan_at": 200}',
                            "--steps", 640, "--out", tmp_path / "r", *TINY], capsys)
    assert code == 3 and "non-finite observation" in err and "update 3" in err


def _state(run: Path):
    return load_checkpoint(run)["engine"]["policy"]


def test_sigkill_mid_run_then_resume_matches_uninterrupted(tmp_path):
    """The real command, killed with SIGKILL while training, resumed: same parameters as a clean run."""
    args = ["--task", "HalfCheetah-v5", "--steps", str(128 * 12), "--n-steps", "128", "--n-epochs", "4",
            "--minibatch-size", "32", "--checkpoint-every", "2", "--quiet", "--tensorboard", "false"]
    exe = [sys.executable, "-m", "hatrl.cli", "train"]
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    clean = subprocess.run([*exe, *args, "--out", str(tmp_path / "clean")], env=env, capture_output=True, text=True)
    assert clean.returncode == 0, clean.stderr
    cut = tmp_path / "cut"
    proc = subprocess.Popen([*exe, *args, "--out", str(cut)], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.time() + 300  # bounds a hang only: the kill waits for the condition, however slow the machine
    p = cut / "progress.csv"
    while not (p.exists() and len(p.read_text().splitlines()) >= 6):  # 5 updates, 4 of them checkpointed
        assert proc.poll() is None and time.time() < deadline, "the run ended or hung before its 5th update"
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    n_rows = len((cut / "progress.csv").read_text().splitlines()) - 1
    assert n_rows < 12, "the run finished before it could be killed; lower the sleep"
    res = subprocess.run([*exe, *args, "--out", str(cut), "--resume"], env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    a, b = _state(tmp_path / "clean"), _state(cut)
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert len((cut / "progress.csv").read_text().splitlines()) == 13


def test_console_script_help_and_tasks():
    exe = Path(sys.executable).parent / "hatrl"
    res = subprocess.run([str(exe), "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "train" in res.stdout and "evaluate" in res.stdout
    res = subprocess.run([str(exe), "train", "--out", "/nonexistent/x"], capture_output=True, text=True)
    assert res.returncode == 2 and "--task is required" in res.stderr and "Traceback" not in res.stderr


def test_evaluate_on_another_task_measures_the_transfer_gap_and_keeps_eval_json(tmp_path, capsys):
    import json

    run = tmp_path / "ant"
    assert main(["train", "--task", "hatrl/AntContinuousGoal-v0", "--steps", "64", "--n-steps", "64", "--n-envs", "1",
                 "--minibatch-size", "32", "--quiet", "--tensorboard", "false", "--out", str(run)]) == 0
    assert main(["evaluate", str(run), "--episodes", "1"]) == 0
    own = (run / "eval.json").read_text()
    assert main(["evaluate", str(run), "--episodes", "1", "--task", "hatrl/TransAntContinuousGoal-v0",
                 "--env-kwargs", '{"max_episode_steps": 30}']) == 0
    other = json.loads((run / "eval-TransAntContinuousGoal-v0.json").read_text())
    assert other["task"] == "hatrl/TransAntContinuousGoal-v0" and other["length_mean"] <= 30
    assert (run / "eval.json").read_text() == own  # the run's own evaluation untouched
    capsys.readouterr()
    assert main(["evaluate", str(run), "--task", "hatrl/WalkerTerrain-v0"]) == 2  # another robot
    assert "is another robot than the one" in capsys.readouterr().err  # by model, before any size
    assert main(["evaluate", str(run), "--env-kwargs", "{}"]) == 2
    assert "--env-kwargs needs --task" in capsys.readouterr().err


@pytest.mark.parametrize("command,hint", [
    ("train", "hatrl: interrupted; continue with the same command and --resume"),
    ("evaluate", "hatrl: interrupted"),  # keeps nothing: run it again
])
def test_ctrl_c_says_how_to_go_on_for_the_command_interrupted(command, hint, monkeypatch, capsys, tmp_path):
    import hatrl.cli

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(hatrl.cli, f"_cmd_{command}", interrupted)
    argv = ["train", "--out", str(tmp_path / "r"), "--task", "hatrl/AntContinuousGoal-v0"] if command == "train" \
        else ["evaluate", str(tmp_path)]
    assert main(argv) == 130
    assert capsys.readouterr().err.strip() == hint


def test_config_flags_parse_back_to_the_same_ppo_config(tmp_path):
    """``config_flags`` (what benchmark scripts pass to ``hatrl train``) names every PPO field as the CLI does."""
    from dataclasses import asdict

    from hatrl.cli import _train_config, config_flags, make_parser
    from hatrl.config import PPOConfig

    ppo = PPOConfig(n_steps=512, minibatch_size=32, lr=2e-5, norm_reward=False, kernels="numpy", target_kl=None)
    argv = ["train", "--task", "InvertedPendulum-v5", "--out", str(tmp_path / "r"), *config_flags(asdict(ppo))]
    cfg = _train_config(make_parser().parse_args(argv))
    assert cfg.ppo == ppo
