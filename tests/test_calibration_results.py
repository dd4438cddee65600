"""benchmarks/calibration.py rewrites its committed results without losing the runs it cannot see: the runs live in
a git-ignored folder of one machine, the results files are what the project keeps."""

from __future__ import annotations

import json

import pytest

from tests.conftest import script_module


@pytest.fixture()
def calibration(tmp_path, monkeypatch):
    for mod in script_module("benchmarks/calibration.py"):
        monkeypatch.setattr(mod, "RESULTS", tmp_path / "results")
        (tmp_path / "results").mkdir()
        yield mod


def test_a_measure_rewrites_its_results_file_keeping_the_rows_of_runs_it_did_not_measure(calibration, tmp_path,
                                                                                           capsys):
    """``--noise`` (as ``--gap``, ``--steering`` and ``--walk``) measures the runs of the candidates it is given, on
    this machine: their rows are replaced in place, the committed rows of every other run stay, new rows follow."""
    from hatrl.train import train
    from tests.conftest import tiny_config

    cand = "ant-zoo-hat-norm-g1"  # a candidate's name; its run here is a tiny HAT run on the counter task
    runs = tmp_path / "runs"
    train(tiny_config("hatrl_test/DictCounter-v0", method="hat", total_steps=64 * 2), runs / cand / "hat" / "seed0",
          progress=False)
    f = tmp_path / "results" / "calibration_noise.md"
    f.write_text("# old heading\n\n| candidate | method | seed | x |\n|---|---|---:|---:|\n"
                 "| other | flat | 0 | kept |\n"
                 f"| {cand} | hat | 0 | stale |\n"
                 "| other | hat | 1 | kept too |\n")
    calibration.main(["--noise", "--candidates", cand, "--runs", str(runs)])
    text = f.read_text()
    assert capsys.readouterr().out.strip() == text.strip()
    assert text.startswith("# Noise: ") and "old heading" not in text and "stale" not in text
    rows = [ln for ln in text.splitlines() if ln.startswith("| ") and ln.split("|")[3].strip().isdigit()]
    assert [r.split("|")[1:4] for r in rows] == [[" other ", " flat ", " 0 "], [f" {cand} ", " hat ", " 0 "],
                                                 [" other ", " hat ", " 1 "]]
    assert rows[0].endswith("| kept |") and rows[2].endswith("| kept too |")
    measured = [c.strip() for c in rows[1].strip("|").split("|")]
    assert measured[3:5] == ["128", "5"]  # the run's env steps; one 5-step episode of the counter task
    assert all(c not in ("", "–") for c in measured[5:])  # a composite: its primitives, gates and log-std paths


def test_summarize_keeps_the_committed_curves_of_runs_not_on_disk(calibration, tmp_path):
    """A run on disk replaces its committed rows; a committed run not on disk stays, its values as they were."""
    results = tmp_path / "results"
    (results / "calibration.csv").write_text(
        "candidate,env_steps,length,method,return,second,seed,skill,task,reward_forward,reward_progress\n"
        "gone,51200,300.0,flat,120.5,2.5,0,1.0,hatrl/WalkerTerrain-v0,80.0,\n"
        "gone,102400,400.0,flat,150.5,3.5,0,2.0,hatrl/WalkerTerrain-v0,90.0,\n"
        "here,51200,1000.0,flat,1.0,nan,0,0.0,hatrl/AntContinuousGoal-v0,,5.0\n")
    runs = tmp_path / "runs"
    run = runs / "here" / "flat" / "seed0"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"config": {"task": "hatrl/AntContinuousGoal-v0"}}))
    (run / "evals.jsonl").write_text(json.dumps({"env_steps": 51200, "return_mean": 900.0, "length_mean": 1000.0,
                                                 "info_at_end_mean": {"goals_reached": 3.0},
                                                 "reward_terms_mean": {"reward_progress": 40.0}}) + "\n")
    calibration.summarize(runs, [51200, 102400])
    import csv

    rows = list(csv.DictReader(open(results / "calibration.csv")))
    assert [(r["candidate"], r["env_steps"], r["skill"]) for r in rows] == [
        ("gone", "51200", "1.0"), ("gone", "102400", "2.0"), ("here", "51200", "3.0")]
    table = (results / "calibration.md").read_text()
    gone = next(ln for ln in table.splitlines() if ln.startswith("| gone |"))
    assert "2.00 [2.00, 2.00]" in gone and "forward 90" in gone and "progress" not in gone
    assert "| here | flat | 1 | 3.00" in table


def test_the_standard_scales_walker_is_the_candidate_it_was_chosen_from(calibration):
    """The candidates stay records of what their runs were made with, and the scale holds the choice: the standard
    scale's walker runs must train what `walker-w2d-sb3pol-ramp` measured (findings item 20), flat and HAT."""
    from hatrl.experiments.jobs import plan
    from hatrl.experiments.scales import get_scale
    from hatrl.experiments.specs import get_experiments

    cand = calibration.CANDIDATES["walker-w2d-sb3pol-ramp"]
    graph, _ = plan(get_experiments("comparison"), get_scale("standard-v1", 1), methods=("finetune", "hat"),
                    tasks=("WalkerHalfSlope",))
    pre = {j.config["method"]: j.config for j in graph.jobs.values()
           if j.id.startswith("runs/pretrain/WalkerTerrain/") and j.config}
    for method, policy in (("gaussian", cand["flat"]), ("hat", cand["hat"])):
        cfg = pre[method]
        assert cfg["env_kwargs"] == cand["env_kwargs"] and cfg["policy_kwargs"] == policy, method
        assert all(cfg["ppo"][k] == v for k, v in cand["ppo"].items()), method
        assert cfg["method_kwargs"].get("kl_max", 10.0) == cand["hat_method"]["kl_max"], method


def test_a_candidate_keeps_the_regularizer_settings_of_its_time(calibration, tmp_path):
    """HAT's defaults move (DR's bound 2 -> 10, findings item 11); a candidate that names no setting must still train
    what its committed rows measured, and one that names its own gets it."""
    def method_kwargs(cand):
        cmd = calibration.train_cmd(cand, "hat", 0, 2048, 1, tmp_path / "r")
        return json.loads(cmd[cmd.index("--method-kwargs") + 1])

    assert method_kwargs("ant-zoo-hat-norm-g1") == {"kl_max": 2.0}
    assert method_kwargs("ant-zoo-hat-norm-g1-kl10") == {"kl_max": 10.0}
    assert method_kwargs("ant-zoo-hat-norm-g1-kl10-a001") == {"kl_max": 10.0, "alpha": 0.001}
    flat = calibration.train_cmd("ant-zoo-hat-norm-g1", "flat", 0, 2048, 1, tmp_path / "r")
    assert "--method-kwargs" not in flat


def test_the_log_std_gradient_paths_measure_the_path_through_the_mean(calibration):
    """``--noise``'s last column: 0 with one primitive (the mean does not depend on its log-std), > 0 once the
    primitives' means and stds are apart, no gradient left on the policy; NaN for state-dependent stds.

    This tests the benchmark's private measure directly, and rightly: its value on a trained run has no known
    answer (the test above checks that ``--noise`` fills the column), while on these built policies the answer is
    known from the product rule (exactly 0 with one primitive), so only here can a wrong gradient path fail."""
    import gymnasium as gym
    import numpy as np
    import torch

    from hatrl.policies.composite_config import CompositeConfig
    from hatrl.policies.mcp import MCPPolicy

    box = lambda n: gym.spaces.Box(-np.inf, np.inf, (n,), np.float32)  # noqa: E731
    obs_space, act_space = gym.spaces.Dict({"state": box(5), "goal": box(2)}), gym.spaces.Box(-1, 1, (3,), np.float32)
    g = torch.Generator().manual_seed(0)
    obs = {"state": torch.randn(12, 5, generator=g), "goal": torch.randn(12, 2, generator=g)}
    small = dict(primitive_trunk=(8,), primitive_branch=(), gating_hidden=(8,), gating_state_hidden=(),
                 gating_goal_hidden=(), critic_hidden=(8,), state_dependent_std=False, mean_init_gain=1.0)
    torch.manual_seed(0)
    one = MCPPolicy(obs_space, act_space, CompositeConfig(n_primitives=1, **small))
    assert calibration._log_std_paths(one, obs) == 0.0
    torch.manual_seed(0)
    many = MCPPolicy(obs_space, act_space, CompositeConfig(n_primitives=4, **small))
    with torch.no_grad():  # stds apart, so that the precision weights depend on them
        many.primitives["log_std"].pre.copy_(torch.linspace(-0.5, 0.5, 12).view(4, 3, 1))
    assert calibration._log_std_paths(many, obs) > 0.1
    assert all(q.grad is None for q in (*one.parameters(), *many.parameters()))
    state_std = MCPPolicy(obs_space, act_space,
                          CompositeConfig(n_primitives=2, **{**small, "state_dependent_std": True}))
    assert np.isnan(calibration._log_std_paths(state_std, obs))  # no log-std parameter to measure


def test_the_mlsh_base_candidate_is_the_standard_scales_mlsh_pretraining_and_its_variants_change_one_thing(
        calibration, tmp_path):
    """`ant-mlsh` must train what the standard sweep's MLSH pretraining trains (the run it diagnoses), and each
    screen candidate only its named change: the master's own rate (valid JSON for --group-lr) and its schedule."""
    from hatrl.experiments.jobs import plan
    from hatrl.experiments.scales import get_scale
    from hatrl.experiments.specs import get_experiments

    graph, _ = plan(get_experiments("comparison"), get_scale("standard-v1", 1), methods=("mlsh",),
                    tasks=("TransAntContinuousGoal",))
    cfg = next(j.config for j in graph.jobs.values() if j.id.startswith("runs/pretrain/AntContinuousGoal/mlsh"))

    def flags(cand):
        cmd = calibration.train_cmd(cand, "mlsh", 300, 2048, 1, tmp_path / cand)
        return {cmd[i][2:]: cmd[i + 1] for i in range(len(cmd) - 1) if cmd[i].startswith("--") and
                not cmd[i + 1].startswith("--")}

    base = flags("ant-mlsh")
    assert base["method"] == "mlsh" and base["task"] == cfg["task"]
    assert json.loads(base["policy-kwargs"]) == cfg["policy_kwargs"]
    assert {k: v for k, v in json.loads(base["method-kwargs"]).items()} == \
        {k: v for k, v in cfg["method_kwargs"].items() if v is not None}
    for k, v in calibration.CANDIDATES["ant-mlsh"]["ppo"].items():
        assert cfg["ppo"][k] == v, k
    fast = flags("ant-mlsh-master1e-3-w20")
    assert json.loads(fast["group-lr"]) == {"master": 1e-3}
    assert json.loads(fast["method-kwargs"]) == {**json.loads(base["method-kwargs"]), "warmup_updates": 20,
                                                 "joint_updates": 180}
    assert {k: v for k, v in fast.items() if k not in ("group-lr", "method-kwargs", "out")} == \
        {k: v for k, v in base.items() if k not in ("method-kwargs", "out")}


def test_mlsh_runs_take_the_mlsh_candidates_alone(calibration, capsys):
    with pytest.raises(SystemExit):
        calibration.main(["--candidates", "ant-zoo-hat-norm-g1", "--methods", "mlsh"])
    assert "--methods mlsh goes with the MLSH candidates" in capsys.readouterr().err
