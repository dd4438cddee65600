"""Transfer plumbing (method-independent parts and finetune): initialization, normalizer, mismatches."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hatrl.cli import main
from hatrl.config import TrainConfig
from hatrl.runs import load_checkpoint
from hatrl.train import train
from tests.conftest import tiny_config, train_interrupted


@pytest.fixture(scope="module")
def source_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("src") / "run"
    train(tiny_config("hatrl_test/DictCounter-v0", total_steps=64 * 2), d, progress=False)
    return d


def _transfer_cfg(source, **kw) -> TrainConfig:
    base = tiny_config("hatrl_test/DictCounter-v0", method="finetune", init_from=str(source), total_steps=64 * 2,
                       seed=5)
    return TrainConfig(**{**base.to_dict(), **kw, "ppo": base.ppo})


def test_finetune_starts_from_the_source_and_trains_every_group(source_run, tmp_path, monkeypatch):
    from hatrl.algos.ppo import PPO

    src = load_checkpoint(source_run)["engine"]
    seen = {}
    orig = PPO.iterate

    def spy(self):
        if "start" not in seen:
            seen["start"] = {k: v.clone() for k, v in self.policy.state_dict().items()}
            seen["norm"] = self.obs_norm.state_dict()
        return orig(self)

    monkeypatch.setattr(PPO, "iterate", spy)
    out = train(_transfer_cfg(source_run), tmp_path / "ft", progress=False)
    for k, v in src["policy"].items():
        assert torch.equal(seen["start"][k], v), f"{k} not loaded from the source"
    end = load_checkpoint(out)["engine"]
    changed = {k for k, v in end["policy"].items() if not torch.equal(v, src["policy"][k])}
    assert any(k.startswith("mean_net") for k in changed) and any(k.startswith("critic") for k in changed)
    # state statistics kept (then updated by the first reset observation), goal statistics restarted
    assert seen["norm"]["state"]["count"] > src["obs_norm"]["state"]["count"]
    assert seen["norm"]["goal"]["count"] < 2
    assert end["counters"]["update_idx"] == 2 and end["counters"]["env_steps"] == 128


def test_transfer_errors_are_clear_and_write_nothing(source_run, tmp_path, capsys):
    def run(*args):
        code = main([str(a) for a in args])
        return code, capsys.readouterr().err

    common = ["--steps", 128, "--n-steps", 64, "--minibatch-size", 32, "--quiet"]
    code, err = run("transfer", "--from", source_run, "--task", "InvertedPendulum-v5", "--method", "finetune",
                    "--out", tmp_path / "a", *common)
    assert code == 2 and "state size (2,)" in err, err
    code, err = run("transfer", "--from", tmp_path / "nowhere", "--task", "hatrl_test/DictCounter-v0",
                    "--method", "finetune", "--out", tmp_path / "b", *common)
    assert code == 2 and "not a hatrl run directory" in err
    code, err = run("transfer", "--from", source_run, "--task", "hatrl_test/DictCounter-v0", "--method",
                    "gaussian", "--out", tmp_path / "c", *common)
    assert code == 2 and "no transfer variant" in err
    code, err = run("train", "--task", "hatrl_test/DictCounter-v0", "--method", "finetune", "--out",
                    tmp_path / "d", *common)
    assert code == 2 and "transfer-only" in err
    code, err = run("transfer", "--from", source_run, "--task", "hatrl_test/DictCounter-v0", "--method",
                    "finetune", "--out", source_run, *common)
    assert code == 2
    code, err = run("transfer", "--from", source_run, "--task", "hatrl_test/DictCounter-v0", "--method",
                    "finetune", "--norm-obs-keys", "state", "--out", tmp_path / "e", *common)
    assert code == 2 and "differs from the source run's ('all'" in err and "give --norm-obs-keys all" in err, err
    code, err = run("transfer", "--from", source_run, "--task", "hatrl_test/DictCounter-v0", "--method",
                    "finetune", "--norm-obs", "false", "--out", tmp_path / "f", *common)
    assert code == 2 and "give --norm-obs true" in err, err
    for name in "abcdef":
        assert not (tmp_path / name).exists()


def test_transfer_resume_equals_uninterrupted(source_run, tmp_path, monkeypatch):

    cfg = _transfer_cfg(source_run, total_steps=64 * 4, checkpoint_every=1)
    full = load_checkpoint(train(cfg, tmp_path / "full", progress=False))["engine"]["policy"]
    train_interrupted(cfg, tmp_path / "cut", monkeypatch, after=2)
    train(cfg, tmp_path / "cut", resume=True, progress=False)
    cut = load_checkpoint(tmp_path / "cut")["engine"]["policy"]
    for k in full:
        assert torch.equal(full[k], cut[k]), k
    assert np.isfinite(load_checkpoint(tmp_path / "cut")["engine"]["obs_norm"]["goal"]["mean"]).all()


def test_finetune_maps_state_columns_when_the_goal_size_differs(tmp_path):
    import numpy as np
    from gymnasium import spaces

    from hatrl.methods.flat import load_every_parameter
    from hatrl.policies.gaussian import GaussianPolicy

    act = spaces.Box(-1, 1, (2,), np.float32)
    box = lambda n: spaces.Box(-np.inf, np.inf, (n,), np.float64)  # noqa: E731
    src = GaussianPolicy(spaces.Dict({"state": box(3), "goal": box(4)}), act)
    tgt = GaussianPolicy(spaces.Dict({"state": box(3), "goal": box(5)}), act)
    fresh = {k: v.clone() for k, v in tgt.state_dict().items()}
    load_every_parameter(tgt, src.state_dict(), {})
    g_t, g_s = tgt.obs_dims["goal"], src.obs_dims["goal"]
    for net in ("mean_net", "critic"):
        k = f"{net}.layers.0.weight"
        w, ws = tgt.state_dict()[k], src.state_dict()[k]
        order = tgt.obs_keys
        t_state = slice(g_t, None) if order[0] == "goal" else slice(0, 3)
        s_state = slice(g_s, None) if order[0] == "goal" else slice(0, 3)
        t_goal = slice(0, g_t) if order[0] == "goal" else slice(3, None)
        assert torch.equal(w[:, t_state], ws[:, s_state])
        assert torch.equal(w[:, t_goal], fresh[k][:, t_goal])
        assert torch.equal(tgt.state_dict()[f"{net}.layers.1.weight"], src.state_dict()[f"{net}.layers.1.weight"])
    other = GaussianPolicy(spaces.Dict({"state": box(3), "goal": box(4)}), spaces.Box(-1, 1, (3,), np.float32))
    with pytest.raises(ValueError, match="sizes differ"):
        load_every_parameter(other, src.state_dict(), {})  # the state sizes are checked before, in init_transfer


def test_option_critic_finetune_maps_state_columns_of_its_batched_first_layers():
    import numpy as np
    from gymnasium import spaces

    from hatrl.methods.flat import load_every_parameter
    from hatrl.policies.option_critic import OptionCriticPolicy

    act = spaces.Box(-1, 1, (2,), np.float32)
    box = lambda n: spaces.Box(-np.inf, np.inf, (n,), np.float64)  # noqa: E731
    torch.manual_seed(0)
    src = OptionCriticPolicy(spaces.Dict({"state": box(3), "goal": box(4)}), act, hidden=(8,))
    torch.manual_seed(1)
    tgt = OptionCriticPolicy(spaces.Dict({"state": box(3), "goal": box(5)}), act, hidden=(8,))
    fresh = {k: v.clone() for k, v in tgt.state_dict().items()}
    load_every_parameter(tgt, src.state_dict(), {})
    mine, theirs = tgt.state_dict(), src.state_dict()
    first = [k for k in mine if mine[k].shape != theirs[k].shape]
    assert {"option_means.weights.0", "terminations.weights.0"} <= set(first) and len(first) == 4
    g_t, g_s = tgt.obs_dims["goal"], src.obs_dims["goal"]
    goal_first = tgt.obs_keys[0] == "goal"
    for k in first:  # [k, in, out] (batched) and [out, in] (nn.Linear): the input axis is 1 in both
        t_state = slice(g_t, None) if goal_first else slice(0, 3)
        s_state = slice(g_s, None) if goal_first else slice(0, 3)
        t_goal = slice(0, g_t) if goal_first else slice(3, None)
        assert torch.equal(mine[k][:, t_state], theirs[k][:, s_state]), k
        assert torch.equal(mine[k][:, t_goal], fresh[k][:, t_goal]), k
    for k in mine:
        if k not in first:
            assert torch.equal(mine[k], theirs[k]), k


def test_the_robot_is_compared_by_model_not_by_size():
    from hatrl.transfer import robot

    cheetah, walker = robot("HalfCheetah-v5"), robot("Walker2d-v5")
    assert cheetah is not None and walker is not None and cheetah != walker  # both 6 actions, 17-d state
    assert robot("hatrl/HalfCheetahWall-v0") == robot("hatrl/HalfCheetahTerrace-v0") == cheetah  # terrain aside
    assert robot("hatrl/WalkerTerrain-v0") == walker
    assert robot("hatrl/AntContinuousGoal-v0") == robot("hatrl/TransAntContinuousGoal-v0") == robot("Ant-v5")
    assert robot("Pendulum-v1") is None and robot("hatrl_test/Counter-v0") is None  # not MuJoCo: sizes only


def test_a_transfer_or_evaluation_onto_another_robot_of_equal_sizes_is_refused(tmp_path, capsys):
    src = tmp_path / "cheetah"
    tiny = ["--n-steps", "64", "--minibatch-size", "32", "--quiet", "--tensorboard", "false"]
    assert main(["train", "--task", "HalfCheetah-v5", "--steps", "64", "--out", str(src), *tiny]) == 0
    capsys.readouterr()
    out = tmp_path / "walker"
    assert main(["transfer", "--from", str(src), "--method", "finetune", "--task", "Walker2d-v5", "--steps", "64",
                 "--out", str(out), *tiny]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Walker2d-v5 (actuated joints thigh_joint, leg_joint" in err, err
    assert "is another robot than the one" in err and "bthigh" in err and not out.exists()
    assert main(["evaluate", str(src), "--episodes", "1", "--task", "Walker2d-v5"]) == 2
    assert "is another robot" in capsys.readouterr().err
    assert not list(src.glob("eval*"))
