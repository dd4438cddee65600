"""Settings presets: a plain command on a hatrl task runs the standard scale's settings, a transfer its source's
PPO, a resume its own saved values; the scale and the CLI read one file."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hatrl.cli import main
from hatrl.config import PPOConfig
from hatrl.presets import default_preset, preset, resolve, task_short_name
from hatrl.runs import read_config

ANT, TRANS = "hatrl/AntContinuousGoal-v0", "hatrl/TransAntContinuousGoal-v0"
SMALL_NETS = '{"primitive_trunk": [16], "gating_hidden": [16], "critic_hidden": [16], "n_primitives": 2}'


def run_cli(args, capsys):
    code = main([str(a) for a in args])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def small_source(tmp_path, capsys, *flags):
    """A small HAT run under the sb3-defaults preset (minibatch 64) and the command that transfers from it."""
    src = tmp_path / "src"
    code, _, err = run_cli(["train", "--task", ANT, "--method", "hat", "--steps", 256, "--preset", "sb3-defaults",
                            "--minibatch-size", 64, "--policy-kwargs", SMALL_NETS, "--out", src, "--quiet", *flags],
                           capsys)
    assert code == 0, err
    return src, ["transfer", "--from", src, "--task", TRANS, "--method", "hat", "--steps", 256, "--quiet"]


def test_the_scale_and_the_presets_are_one_source():
    from hatrl.experiments.scales import (
        CALIBRATED_METHODS,
        CALIBRATED_POLICIES,
        CALIBRATED_PPO,
        SCALES,
        STANDARD_VERSIONS,
        WALKER_PPO,
        mlsh_schedule,
    )

    std = preset("standard")
    assert {**CALIBRATED_PPO, "n_steps": SCALES["standard"].n_steps} == std["ppo"]
    assert CALIBRATED_POLICIES == std["policy"] and CALIBRATED_METHODS == std["method"]
    assert SCALES["standard"].task_ppo == {"WalkerTerrain": WALKER_PPO, "WalkerHalfSlope": WALKER_PPO}
    for name in STANDARD_VERSIONS:  # the data follows MLSH's rule: the master's lifetime in env steps
        v = preset(name)
        assert v["method"]["mlsh"] == mlsh_schedule(v["ppo"]["n_steps"] * v.get("n_envs", 1)), name
        sc = SCALES[name]
        assert (sc.name, sc.n_steps, sc.n_envs, sc.family_ppo) == (name, v["ppo"]["n_steps"], v.get("n_envs", 1),
                                                                   v.get("family_ppo", {}))
    for p in (preset(n) for n in ("sb3-defaults", *STANDARD_VERSIONS)):  # every PPO key is a PPOConfig field
        for fam in ({}, *p.get("family_ppo", {}).values()):
            PPOConfig(**{**p.get("ppo", {}), **fam})
            for t in p.get("tasks", {}).values():
                PPOConfig(**{**p.get("ppo", {}), **fam, **t.get("ppo", {})})


def test_standard_is_the_current_version_and_a_version_states_what_it_changes():
    from hatrl.experiments.scales import SCALES, STANDARD, STANDARD_VERSIONS
    from hatrl.presets import canonical

    assert canonical("standard") == STANDARD in STANDARD_VERSIONS and SCALES["standard"] is SCALES[STANDARD]
    assert preset("standard") == preset(STANDARD) and canonical("standard-v2") == "standard-v2"
    v1, v2 = preset("standard-v1"), preset("standard-v2")
    assert v2["n_envs"] == 8 and "n_envs" not in v1
    assert {k: v2["ppo"][k] for k in ("n_steps", "minibatch_size", "n_epochs", "lr")} == {
        "n_steps": 64, "minibatch_size": 128, "n_epochs": 5, "lr": 8 * v1["ppo"]["lr"]}
    changed = ("n_steps", "minibatch_size", "n_epochs", "lr")
    assert {k: v for k, v in v2["ppo"].items() if k not in changed} == {
        k: v for k, v in v1["ppo"].items() if k not in changed}
    assert v2["policy"] == v1["policy"] and v2["method"] == v1["method"]  # what it does not set is the base's
    assert v2["tasks"]["WalkerTerrain"]["env"] == v1["tasks"]["WalkerTerrain"]["env"]  # tables merged key by key
    assert v2["tasks"]["WalkerTerrain"]["ppo"]["gamma"] == v1["tasks"]["WalkerTerrain"]["ppo"]["gamma"]
    assert v2["transfer"]["hat"]["method"] == v1["transfer"]["hat"]["method"]
    assert v2["transfer"]["hat"]["ppo"]["group_lr"]["gating"] == 8 * v1["transfer"]["hat"]["ppo"]["group_lr"]["gating"]
    hat, flat = resolve("standard-v2", ANT, "hat"), resolve("standard-v2", ANT, "gaussian")
    assert hat["ppo"]["anneal_lr"] is True and "anneal_lr" not in flat["ppo"]  # by policy family
    assert hat["n_envs"] == flat["n_envs"] == 8
    assert resolve("standard-v2", "hatrl/WalkerTerrain-v0", "hat")["ppo"]["anneal_lr"] is True  # under the task's


@pytest.mark.parametrize("table, match", [
    ({"a": {"alias": "b", "ppo": {"lr": 1.0}}, "b": {}}, "is an alias of 'b' and may set nothing else"),
    ({"a": {"alias": "b"}, "b": {"alias": "a"}}, "cycle: a -> b -> a"),
    ({"a": {"alias": "zz"}}, "its alias 'zz' is not a preset"),
    ({"a": {"base": "zz"}}, "its base 'zz' is not a preset"),
    ({"a": {"base": "b"}, "b": {"base": "a"}}, "must be a preset of its own values"),
    ({"a": {"base": "b"}, "b": {"alias": "c"}, "c": {}}, "must be a preset of its own values"),
])
def test_a_broken_alias_or_base_is_one_clear_error(monkeypatch, table, match):
    import hatrl.presets as presets_mod
    from hatrl.errors import ConfigError

    monkeypatch.setattr(presets_mod, "_load", lambda: table)
    with pytest.raises(ConfigError, match=match):
        presets_mod.preset("a")


def test_a_run_at_standard_v2_records_its_version_envs_and_schedule(tmp_path, capsys):
    out = tmp_path / "v2"
    code, stdout, err = run_cli(["train", "--task", ANT, "--method", "hat", "--steps", 512, "--preset", "standard-v2",
                                 "--out", out, "--quiet"], capsys)
    assert code == 0, err
    cfg = read_config(out)
    assert (cfg.preset, cfg.n_envs, cfg.ppo.n_steps, cfg.batch_size) == ("standard-v2", 8, 64, 512)
    assert cfg.ppo.anneal_lr is True and cfg.ppo.minibatch_size == 128 and cfg.ppo.lr == 1.6e-4
    assert stdout.splitlines()[0].startswith(f"hat on {ANT} (preset standard-v2)") and "; 8 envs;" in stdout
    code, _, err = run_cli(["transfer", "--from", out, "--task", TRANS, "--method", "hat", "--steps", 512,
                            "--out", tmp_path / "t", "--quiet"], capsys)
    assert code == 0, err
    t = read_config(tmp_path / "t")  # the source's PPO and envs, its version's transfer settings over them
    assert (t.n_envs, t.ppo.n_steps, t.ppo.anneal_lr, t.ppo.lr) == (8, 64, True, 1.6e-4)
    assert t.preset == "standard-v2" and t.ppo.group_lr == {"gating": 1.6e-3}  # whatever `standard` names
    assert t.method_kwargs["keep_critic"] is True and t.method_kwargs["gating_start"] == "source-blend"


@pytest.mark.parametrize("current", ["standard-v1", "standard-v2"])
def test_a_transfer_takes_the_transfer_settings_of_its_sources_version(tmp_path, capsys, monkeypatch, current):
    """The committed pretrainings (standard-v1's, recording no preset) transfer at standard-v1's settings whichever
    version ``standard`` names; the experiments' transfer of the same job at that version is the same config."""
    import dataclasses

    import hatrl.presets as presets_mod
    from hatrl.experiments.jobs import plan
    from hatrl.experiments.scales import get_scale
    from hatrl.experiments.specs import get_experiments
    from hatrl.presets import standard_version_of

    table = presets_mod.presets()
    table["standard"]["alias"] = current
    monkeypatch.setattr(presets_mod, "_load", lambda: table)
    src = Path(__file__).parents[1] / "pretrained" / "ant" / "hat"
    s = read_config(src)
    assert s.preset is None and standard_version_of(s.task, s.method, s.n_envs, s.ppo.__dict__) == "standard-v1"
    code, _, err = run_cli(["transfer", "--from", src, "--task", TRANS, "--method", "hat", "--steps", 512,
                            "--out", tmp_path / "t", "--quiet"], capsys)
    assert code == 0, err
    t = read_config(tmp_path / "t")
    assert t.preset == "standard-v1" and t.ppo.group_lr == {"gating": 2e-4} and t.ppo.lr == 2e-5 and t.n_envs == 1
    graph, _ = plan(get_experiments("comparison"), get_scale("standard-v1", 1), methods=("hat",),
                    tasks=("TransAntContinuousGoal",))
    (job,) = [j for j in graph.jobs.values() if j.id.startswith("runs/transfer/") and j.config]
    assert job.config["ppo"] == dataclasses.asdict(t.ppo) and job.config["method_kwargs"] == t.method_kwargs


def test_a_version_changes_a_fields_value_whole():
    from hatrl.presets import _merged

    base = {"ppo": {"group_lr": {"gating": 1.0, "critic": 2.0}, "lr": 1.0}, "method": {"hat": {"a": 1, "b": 2}},
            "transfer": {"hat": {"ppo": {"group_lr": {"gating": 1.0}}, "method": {"x": 1, "y": 2}}}}
    over = {"ppo": {"group_lr": {"gating": 3.0}}, "method": {"hat": {"a": 5}},
            "transfer": {"hat": {"ppo": {"group_lr": {}}, "method": {"x": 9}}}}
    assert _merged(base, over) == {
        "ppo": {"group_lr": {"gating": 3.0}, "lr": 1.0}, "method": {"hat": {"a": 5, "b": 2}},
        "transfer": {"hat": {"ppo": {"group_lr": {}}, "method": {"x": 9, "y": 2}}}}


def test_resolve_by_task_and_method():
    assert default_preset(ANT) == "standard" and default_preset("HalfCheetah-v5") == "sb3-defaults"
    assert task_short_name("hatrl/WalkerHalfSlope-v0") == "WalkerHalfSlope" and task_short_name("Ant-v5") == "Ant"
    walker = resolve("standard-v1", "hatrl/WalkerTerrain-v0", "hat")
    assert walker["ppo"]["lr"] == 5.05e-5 and walker["ppo"]["minibatch_size"] == 32  # the task's over the common
    assert walker["policy_kwargs"]["activation"] == "tanh" and walker["policy_kwargs"]["gating_normalized"] is True
    assert walker["env_kwargs"] == {"slope_ramp": 10.0} and walker["method_kwargs"] == {"kl_max": 10.0}
    t = resolve("standard", TRANS, "hat", transfer=True)
    table = preset("standard")["transfer"]
    assert t["policy_kwargs"] == {}  # the source's networks
    assert t["method_kwargs"] == table["hat"]["method"] and t["transfer_ppo"] == table["hat"]["ppo"]
    assert resolve("standard", TRANS, "finetune", transfer=True)["transfer_ppo"] == table["finetune"]["ppo"]
    assert resolve("standard", TRANS, "gaussian")["transfer_ppo"] == {}  # Scratch: no transfer
    assert resolve("sb3-defaults", "Ant-v5", "gaussian") == {"ppo": {}, "policy_kwargs": {}, "method_kwargs": {},
                                                             "env_kwargs": {}, "transfer_ppo": {}, "n_envs": 1}


def test_a_presets_transfer_settings_go_over_the_sources(tmp_path, capsys, monkeypatch):
    """``transfer.<method>``'s PPO fields go over the source run's and its method kwargs are the transfer's;
    the given flags over both."""
    import hatrl.presets as presets_mod

    table = presets_mod.presets()
    table["standard"]["alias"] = "standard-v1"  # whatever the current version
    table["standard-v1"]["transfer"] = {"hat": {"ppo": {"group_lr": {"gating": 2e-4}}, "method": {"keep_critic": True}}}
    monkeypatch.setattr(presets_mod, "_load", lambda: table)
    src, t = small_source(tmp_path, capsys, "--n-steps", 128)
    code, _, err = run_cli([*t, "--out", tmp_path / "t"], capsys)
    assert code == 0, err
    cfg = read_config(tmp_path / "t")
    assert cfg.ppo.group_lr == {"gating": 2e-4} and cfg.ppo.n_steps == 128  # the preset's over the source's
    assert cfg.method_kwargs["keep_critic"] is True and cfg.method_kwargs["period"] == 5
    code, _, err = run_cli([*t, "--out", tmp_path / "t2", "--method-kwargs", '{"keep_critic": false}'], capsys)
    assert code == 0, err
    assert read_config(tmp_path / "t2").method_kwargs["keep_critic"] is False


def test_a_plain_train_on_a_hatrl_task_runs_the_standard_settings(tmp_path, capsys):
    out = tmp_path / "hat"
    code, stdout, err = run_cli(["train", "--task", ANT, "--method", "hat", "--steps", 512, "--out", out, "--quiet"],
                                capsys)
    assert code == 0, err
    from hatrl.experiments.scales import STANDARD

    cfg = read_config(out)
    std = resolve("standard", ANT, "hat")
    assert cfg.preset == STANDARD  # the version the alias names
    assert all(getattr(cfg.ppo, k) == v for k, v in std["ppo"].items()) and cfg.n_envs == std["n_envs"]
    assert cfg.policy_kwargs == std["policy_kwargs"] and cfg.method_kwargs["kl_max"] == 10.0
    first = stdout.splitlines()[0]
    assert first.startswith(f"hat on {ANT} (preset {STANDARD}): PPO n_steps {std['ppo']['n_steps']}")
    assert f"lr {std['ppo']['lr']}" in first


def test_a_stock_task_keeps_the_engine_defaults_and_given_values_win(tmp_path, capsys):
    out = tmp_path / "pend"
    code, _, err = run_cli(["train", "--task", "InvertedPendulum-v5", "--steps", 128, "--n-steps", 64,
                            "--minibatch-size", 32, "--out", out, "--quiet"], capsys)
    assert code == 0, err
    cfg = read_config(out)
    assert cfg.preset == "sb3-defaults" and cfg.policy_kwargs == {}
    assert cfg.ppo == PPOConfig(n_steps=64, minibatch_size=32)
    out = tmp_path / "ant"  # given policy kwargs go over the preset's, key by key
    code, _, err = run_cli(["train", "--task", ANT, "--steps", 512, "--out", out, "--quiet", "--lr", "1e-4",
                            "--policy-kwargs", '{"hidden": [32, 32]}'], capsys)
    assert code == 0, err
    cfg = read_config(out)
    assert cfg.ppo.lr == 1e-4 and cfg.ppo.n_steps == preset("standard")["ppo"]["n_steps"]
    assert cfg.policy_kwargs == {"hidden": [32, 32], "activation": "relu", "log_std_init": -2.0}


def test_a_transfer_takes_its_source_runs_ppo_unless_told_otherwise(tmp_path, capsys):
    src, t = small_source(tmp_path, capsys, "--n-steps", 128, "--lr", "7e-5")
    code, stdout, err = run_cli([*t, "--out", tmp_path / "t1"], capsys)
    assert code == 0, err
    cfg = read_config(tmp_path / "t1")
    transfer_ppo = preset("standard")["transfer"]["hat"].get("ppo", {})
    assert cfg.ppo == PPOConfig(**{**read_config(src).ppo.__dict__, **transfer_ppo})  # the source's (lr 7e-5,
    # 128 steps), not the standard preset's, with HAT's transfer settings over them
    assert f"PPO from {src}" in stdout.splitlines()[0]
    code, _, err = run_cli([*t, "--out", tmp_path / "t2", "--lr", "3e-5"], capsys)
    assert code == 0, err
    assert read_config(tmp_path / "t2").ppo.lr == 3e-5 and read_config(tmp_path / "t2").ppo.n_steps == 128
    code, _, err = run_cli([*t, "--out", tmp_path / "t3", "--preset", "standard-v1", "--steps", 512], capsys)
    assert code == 0, err
    assert read_config(tmp_path / "t3").ppo.lr == 2e-5 and read_config(tmp_path / "t3").ppo.n_steps == 512


def test_a_transfer_takes_its_source_runs_envs_and_a_preset_states_its_own(tmp_path, capsys, monkeypatch):
    """A transfer's update is its source's (n_steps x n_envs), unless told otherwise; a preset's ``n_envs`` is what
    a new run gets for the flag it was not given, and a bad one is one clear error."""
    import hatrl.presets as presets_mod

    src, t = small_source(tmp_path, capsys, "--n-steps", 32, "--n-envs", 4)
    code, stdout, err = run_cli([*t, "--out", tmp_path / "t1"], capsys)
    assert code == 0, err
    cfg = read_config(tmp_path / "t1")
    assert (cfg.n_envs, cfg.ppo.n_steps, cfg.batch_size) == (4, 32, 128)  # the source's update, not 1 x 32
    assert "; 4 envs;" in stdout.splitlines()[0]
    code, _, err = run_cli([*t, "--out", tmp_path / "t2", "--n-envs", 2], capsys)
    assert code == 0, err
    assert read_config(tmp_path / "t2").n_envs == 2  # given: wins
    table = presets_mod.presets()
    table["standard"]["alias"] = "standard-v1"  # whatever the current version
    table["standard-v1"]["n_envs"] = 2
    monkeypatch.setattr(presets_mod, "_load", lambda: table)
    out = tmp_path / "own"
    code, _, err = run_cli(["train", "--task", ANT, "--method", "gaussian", "--steps", 1024, "--out", out,
                            "--quiet"], capsys)
    assert code == 0, err
    assert read_config(out).n_envs == 2 and read_config(out).ppo.n_steps == 512
    for bad, match in ((0, "n_envs must be an integer >= 1, got 0"), ("8", "n_envs must be an integer")):
        table["standard-v1"]["n_envs"] = bad
        code, _, err = run_cli(["train", "--task", ANT, "--steps", 1024, "--out", tmp_path / f"bad{bad}",
                                "--quiet"], capsys)
        assert code == 2 and match in err and not (tmp_path / f"bad{bad}").exists()
    del table["standard-v1"]["n_envs"]
    table["standard-v1"]["tasks"]["AntContinuousGoal"] = {"n_envs": 4}
    code, _, err = run_cli(["train", "--task", ANT, "--steps", 1024, "--out", tmp_path / "task", "--quiet"], capsys)
    assert code == 2 and "not for task 'AntContinuousGoal'" in err


def test_resume_runs_the_saved_values_whatever_the_presets_say(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    base = ["train", "--task", ANT, "--method", "hat", "--steps", 256, "--out", out, "--quiet",
            "--policy-kwargs", SMALL_NETS]
    code, _, err = run_cli([*base, "--preset", "sb3-defaults", "--n-steps", 128, "--minibatch-size", 64], capsys)
    assert code == 0, err
    saved = json.loads(Path(out, "config.json").read_text())["config"]
    code, _, err = run_cli([*base, "--steps", 384, "--resume"], capsys)  # the short command: its own values
    assert code == 0, err
    cfg = json.loads(Path(out, "config.json").read_text())["config"]
    assert cfg == {**saved, "total_steps": 384}
    code, _, err = run_cli([*base, "--steps", 384, "--resume", "--lr", "1e-3"], capsys)  # a value given differently
    assert code == 2 and "ppo.lr" in err and "differs" in err


@pytest.mark.parametrize("cmd", ["train", "transfer"])
def test_an_unknown_preset_is_one_clear_line(tmp_path, capsys, cmd):
    extra = ["--from", Path(__file__).parents[1] / "pretrained" / "ant" / "hat", "--method", "hat"] \
        if cmd == "transfer" else []
    code, _, err = run_cli([cmd, "--task", TRANS, *extra, "--preset", "nope", "--out", tmp_path / "x"], capsys)
    assert code == 2 and err.count("\n") == 1 and "choose one of: sb3-defaults, standard" in err
    assert not (tmp_path / "x").exists()
