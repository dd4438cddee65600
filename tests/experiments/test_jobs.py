"""The job graph: ids, shared pretrainings, staged runs, the specs of the six experiments, user errors."""

from __future__ import annotations

import math

import pytest
from toy import TOY_SCALE, toy_experiment

from hatrl.cli import main
from hatrl.errors import ConfigError
from hatrl.experiments.jobs import Job, JobGraph, kwargs_tag, plan, spec_policy_kwargs
from hatrl.experiments.scales import get_scale
from hatrl.experiments.specs import EXPERIMENTS, fmt_steps, get_experiments
from hatrl.paper import PAPER_METHODS

CORE = ("hat", "mcp", "finetune", "scratch")  # registered by the committed methods


def test_pretraining_is_one_job_shared_by_its_transfers():
    graph, manifests = plan([toy_experiment()], TOY_SCALE)
    kinds = [j.id.split("/")[1] for j in graph.jobs.values()]
    # per seed: one scratch, ONE pretraining, two transfers (panels A and B) that both need it
    assert sorted(kinds) == sorted(["scratch", "pretrain", "transfer", "transfer"] * TOY_SCALE.seeds)
    for seed in range(TOY_SCALE.seeds):
        pre = f"runs/pretrain/Counter/gaussian/256/seed{seed}"
        users = [j.id for j in graph.jobs.values() if pre in j.deps]
        assert len(users) == 2 and all(graph.jobs[u].init_from == pre for u in users)
        assert graph.downstream(pre) == set(users)
    a, b = (s for s in manifests[0]["series"] if s["label"] == "Finetune")
    assert a["seeds"]["0"]["pretrain"] == b["seeds"]["0"]["pretrain"]
    assert a["seeds"]["0"]["run"] != b["seeds"]["0"]["run"]


def test_planning_twice_into_one_graph_adds_nothing():
    graph, _ = plan([toy_experiment()], TOY_SCALE)
    n = len(graph)
    plan([toy_experiment(name="again")], TOY_SCALE, graph=graph)
    assert len(graph) == n


def test_conflicting_job_under_one_id_is_refused():
    g = JobGraph()
    g.add(Job("runs/x", "train", 0, steps=1))
    g.add(Job("runs/x", "train", 0, steps=1))  # equal: deduplicated
    with pytest.raises(ValueError, match="two different jobs"):
        g.add(Job("runs/x", "train", 1, steps=1))
    with pytest.raises(ValueError, match="not in the graph"):
        g.add(Job("runs/y", "train", 0, deps=("runs/missing",)))


def test_staged_pretraining_is_a_chain_of_extend_jobs():
    graph, _ = plan([toy_experiment(staged=True)], TOY_SCALE)
    first = graph.jobs["runs/pretrain/Counter/gaussian/staged/128/seed0"]
    second = graph.jobs["runs/pretrain/Counter/gaussian/staged/128-256/seed0"]
    assert first.kind == "train" and first.config["total_steps"] == 128
    assert second.kind == "extend" and second.extends == first.id and first.id in second.deps
    assert second.config["total_steps"] == 256 and second.steps == 128  # only the increment is new work
    other = {k: v for k, v in second.config.items() if k != "total_steps"}
    assert other == {k: v for k, v in first.config.items() if k != "total_steps"}
    assert any(j.init_from == second.id for j in graph.jobs.values())


def test_kwargs_tag_names_only_non_defaults_and_resolves_all():
    tag, kw = kwargs_tag("hat", {"alpha": 0.0}, transfer=False)
    assert tag == "-alpha0" and kw["alpha"] == 0.0 and "beta" in kw
    tag, kw = kwargs_tag("hat", {"period": 5}, transfer=True)  # the default period: no tag
    assert tag == "" and kw["period"] == 5
    with pytest.raises(ConfigError, match="unknown --method"):
        kwargs_tag("no-such-method", {}, transfer=False)


@pytest.mark.parametrize("scale", ["quick", "paper"])
def test_the_six_experiments_plan_together_and_share_pretrainings(scale):
    sc = get_scale(scale)
    together, _ = plan(get_experiments("all"), sc, methods=CORE)
    apart = sum(len(plan([e], sc, methods=CORE)[0]) for e in EXPERIMENTS.values())
    assert len(together) < apart  # e.g. HAT's ant pretraining feeds comparison, period, ablation
    pre, tr = fmt_steps(sc.pretrain_steps), fmt_steps(sc.transfer_steps)
    hat_pre = f"runs/pretrain/AntContinuousGoal/hat/{pre}/seed0"
    users = [j.id for j in together.jobs.values() if hat_pre in j.deps]
    # the comparison's HAT transfer, which is also the period experiment's default P
    assert f"runs/transfer/TransAntContinuousGoal/hat/{tr}/from-AntContinuousGoal.hat.{pre}/seed0" in users
    assert any("/hat-period1/" in u for u in users)  # the period experiment
    assert any(u.startswith("rollouts/random-weights/") for u in users)  # the ablation's ant rollouts
    n_seeds = {j.seed for j in together.jobs.values()}
    assert n_seeds == set(range(sc.seeds))
    transfers = [j for j in together.jobs.values() if j.id.startswith("runs/transfer/TransAnt")
                 and "/staged/" not in j.id]
    assert {j.config["total_steps"] for j in transfers} == {sc.transfer_steps}


def test_every_method_spec_maps_to_registered_methods_or_is_skippable():
    from hatrl.methods import METHODS as REGISTERED

    for key in CORE:
        m = PAPER_METHODS[key]
        assert m.transfer in REGISTERED and (m.pretrain is None or m.pretrain in REGISTERED)


def test_bad_experiment_scale_and_filters_are_clear_errors(tmp_path, capsys):
    with pytest.raises(ConfigError, match="unknown experiment 'nope'.*comparison"):
        get_experiments("nope")
    with pytest.raises(ConfigError, match="unknown --scale 'huge'.*quick"):
        get_scale("huge")
    with pytest.raises(ConfigError, match="unknown --methods"):
        plan(get_experiments("comparison"), get_scale("quick"), methods=("hatt",))
    with pytest.raises(ConfigError, match="no arm left"):
        plan(get_experiments("period"), get_scale("quick"), methods=("mcp",))
    for argv in (["experiment", "nope", "--out", str(tmp_path)],
                 ["experiment", "comparison", "--scale", "huge", "--out", str(tmp_path)],
                 ["experiment", "comparison", "--seeds", "0", "--out", str(tmp_path)],
                 ["experiment", "comparison", "--backend", "slurm", "--out", str(tmp_path)],
                 ["report", str(tmp_path / "empty")]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("hatrl: error:"), err


def test_dry_run_prints_the_plan(tmp_path, capsys):
    assert main(["experiment", "comparison", "--scale", "quick", "--out", str(tmp_path / "r"), "--dry-run",
                 "--methods", "hat,scratch", "--tasks", "TransAntContinuousGoal"]) == 0
    out = capsys.readouterr().out
    assert "runs/pretrain/AntContinuousGoal/hat/300k/seed2" in out and "Walker" not in out
    assert "CPU-hours" in out
    assert not (tmp_path / "r").exists()  # a dry run writes nothing


@pytest.mark.parametrize(("scale", "task", "std"), [("quick", "AntContinuousGoal", 0.5),
                                                     ("standard", "AntContinuousGoal", math.exp(-2.0)),
                                                     ("standard", "WalkerTerrain", 1.0)])
def test_every_method_of_the_experiments_starts_at_the_composites_action_noise(scale, task, std):
    """The comparison must not turn on initial noise: each spec's first policy at each scale on each task (its
    calibration of the networks included, the walker's own at the standard scale) has the composite's initial
    std."""
    import gymnasium as gym
    import numpy as np
    import torch

    import hatrl.envs  # noqa: F401  (registers the tasks)
    from hatrl.methods import METHODS as REGISTERED
    from hatrl.methods import get_method

    env = gym.make(f"hatrl/{task}-v0")
    obs_space, act_space = env.observation_space, env.action_space
    env.close()
    torch.manual_seed(0)
    n = 4096
    obs = {k: torch.as_tensor(np.stack([sp.sample() for _ in range(n)]), dtype=torch.float32).clamp(-3, 3)
           for k, sp in obs_space.spaces.items()}
    stds = {}
    for key, spec in PAPER_METHODS.items():
        name = spec.pretrain or spec.transfer
        if name not in REGISTERED:
            continue
        m = get_method(name)
        pol = m.make_policy(obs_space, act_space, spec_policy_kwargs(spec, get_scale(scale), task),
                            m.resolve_kwargs(spec.pretrain_kwargs))
        with torch.no_grad():
            step = pol.act(obs, pol.initial_state(n))
        # E[-log N(a; mu, sigma)] = sum_j 0.5 log(2 pi e sigma_j^2): the geometric-mean std of the action noise
        ent = -step.log_prob.double().mean().item()
        stds[key] = float(np.exp(ent / act_space.shape[0] - 0.5 * np.log(2 * np.pi * np.e)))
    assert {"hat", "mcp", "finetune", "scratch", "option-critic", "mlsh"} <= set(stds)
    assert all(abs(s / std - 1) < 0.1 for s in stds.values()), stds


@pytest.mark.parametrize("version", ["standard-v1", "standard-v2"])
def test_the_standard_scale_runs_every_method_with_the_calibration(version):
    """Every run of each version of the standard scale gets its PPO (its policy family's over it), its family's
    calibrated networks and HAT's DR bound; a spec's own kwargs still win (the ablation's alpha 0), transfers build
    their networks as their sources did, and the quick scale's ids and configs are as before (no calibration:
    nothing added to them)."""
    from hatrl.algos.regularizers import DEFAULT_KL_MAX
    from hatrl.experiments.scales import CALIBRATED_METHODS, CALIBRATED_POLICIES

    sc = get_scale(version)
    graph, _ = plan(get_experiments("comparison"), sc, tasks=("TransAntContinuousGoal",))
    plan(get_experiments("ablation"), sc, graph=graph)
    jobs = [j for j in graph.jobs.values() if j.config]
    assert {j.config["method"] for j in jobs} >= {"hat", "mcp", "gaussian", "finetune", "option-critic", "mlsh"}
    walker = 0
    for j in jobs:
        ppo, task = j.config["ppo"], j.config["task"].split("/")[-1][:-3]
        built_on = j.id.split("/")[2] if j.id.startswith(("runs/pretrain/", "runs/scratch/")) else \
            j.id.split("/from-")[1].split(".")[0]  # a transfer's networks are its source's
        walker += task in ("WalkerTerrain", "WalkerHalfSlope")
        own = sc.transfer_ppo.get(j.config["method"], {}) if j.id.startswith("runs/transfer/") else {}
        family = "composite" if j.config["method"] in ("hat", "mcp") else "flat"
        want = {**sc.ppo, **sc.family_ppo.get(family, {}), **sc.task_ppo.get(task, {}), **own}
        assert ppo["n_steps"] == sc.n_steps and all(ppo[k] == v for k, v in want.items()), j.id
        assert j.config["n_envs"] == sc.n_envs and ppo["anneal_lr"] is (version == "standard-v2"
                                                                        and family == "composite"), j.id
        assert j.config["env_kwargs"] == sc.task_env_kwargs.get(task, {}), j.id
        assert j.config["policy_kwargs"] == {**CALIBRATED_POLICIES[family],
                                             **sc.task_policy_kwargs.get(built_on, {}).get(family, {})}, j.id
    assert walker  # the ablation's walker pair: the walker's own calibration
    pre = {j.id: j for j in jobs if j.id.startswith("runs/pretrain/") and j.config["method"] == "hat"}
    assert pre and all(j.config["method_kwargs"]["kl_max"] == CALIBRATED_METHODS["hat"]["kl_max"]
                       for j in pre.values())
    no_dr = [j for j in pre.values() if j.config["method_kwargs"]["alpha"] == 0.0]
    assert no_dr and all(j.config["method_kwargs"]["kl_max"] == 10.0 and "/hat-alpha0-" in j.id
                         for j in no_dr)  # the ablation's own kwarg over the scale's
    assert all(("critic_hidden64x64" if "/Walker" in j.id else "critic_hidden256x256") in j.id
               for j in pre.values())  # list values named readably
    quick, _ = plan(get_experiments("comparison"), get_scale("quick"), tasks=("TransAntContinuousGoal",))
    hat = quick.jobs["runs/pretrain/AntContinuousGoal/hat/300k/seed0"]
    assert hat.config["policy_kwargs"] == {} and hat.config["method_kwargs"]["kl_max"] == DEFAULT_KL_MAX
    assert hat.config["ppo"]["n_steps"] == 2048


def test_a_task_calibration_reaches_the_runs_on_that_task_and_no_other():
    """``Scale.task_ppo`` and ``task_env_kwargs`` set the PPO and task keywords of every run on their task
    (pretraining on the source, transfer and Scratch on the target); ``Scale.task_policy_kwargs`` the networks
    of the runs built on it (the pretraining, Scratch), while a transfer keeps its source's networks; the ant
    pair's runs stay as the scale has them."""
    from dataclasses import replace

    from hatrl.experiments.scales import CALIBRATED_POLICIES, SCALES

    CALIBRATED_PPO = SCALES["standard-v1"].ppo  # one version's, whatever `standard` names
    # different settings per task, so that a run taking its source's where it should take its target's shows
    src_ppo, tgt_ppo = {"lr": 5e-5, "n_epochs": 20}, {"lr": 4e-5, "n_epochs": 15}
    src_env, tgt_env = {"slope_ramp": 10.0}, {"slope_ramp": 8.0}
    src_pk = {"hidden": [64, 64], "activation": "tanh", "log_std_init": 0.0}
    tgt_pk = {"hidden": [32, 32], "activation": "tanh", "log_std_init": 0.0}
    sc = replace(get_scale("standard-v1"), task_ppo={"WalkerTerrain": src_ppo, "WalkerHalfSlope": tgt_ppo},
                 transfer_ppo={}, transfer_kwargs={},  # a transfer's own settings go over these (tested below)
                 task_env_kwargs={"WalkerTerrain": src_env, "WalkerHalfSlope": tgt_env},
                 task_policy_kwargs={"WalkerTerrain": {"flat": src_pk}, "WalkerHalfSlope": {"flat": tgt_pk}})
    graph, _ = plan(get_experiments("comparison"), sc, methods=("finetune", "scratch", "hat"),
                    tasks=("WalkerHalfSlope", "TransAntContinuousGoal"))
    jobs = [j for j in graph.jobs.values() if j.config and j.id.endswith("/seed0")]
    by = {(j.config["task"].split("/")[-1], j.config["method"], j.id.split("/")[1]): j for j in jobs}
    on_source = [("WalkerTerrain-v0", "gaussian", "pretrain"), ("WalkerTerrain-v0", "hat", "pretrain")]
    on_target = [("WalkerHalfSlope-v0", "finetune", "transfer"), ("WalkerHalfSlope-v0", "gaussian", "scratch"),
                 ("WalkerHalfSlope-v0", "hat", "transfer")]
    for keys, ppo_want, env_want in ((on_source, src_ppo, src_env), (on_target, tgt_ppo, tgt_env)):
        for key in keys:
            ppo = by[key].config["ppo"]
            assert all(ppo[k] == v for k, v in ppo_want.items()) and ppo["n_steps"] == 512, key
            assert ppo["minibatch_size"] == CALIBRATED_PPO["minibatch_size"], key  # the scale's, under the task's
            assert by[key].config["env_kwargs"] == env_want, key
    assert by[("WalkerTerrain-v0", "gaussian", "pretrain")].config["policy_kwargs"] == src_pk
    assert by[("WalkerHalfSlope-v0", "finetune", "transfer")].config["policy_kwargs"] == src_pk  # its source's
    assert by[("WalkerHalfSlope-v0", "gaussian", "scratch")].config["policy_kwargs"] == tgt_pk  # built on the target
    assert by[("WalkerTerrain-v0", "gaussian", "pretrain")].id in by[("WalkerHalfSlope-v0", "finetune",
                                                                       "transfer")].init_from
    assert by[("WalkerTerrain-v0", "hat", "pretrain")].config["policy_kwargs"] == CALIBRATED_POLICIES["composite"]
    assert "hidden64x64" in by[("WalkerTerrain-v0", "gaussian", "pretrain")].id
    for key in [("AntContinuousGoal-v0", "gaussian", "pretrain"), ("TransAntContinuousGoal-v0", "gaussian",
                                                                    "scratch")]:
        cfg = by[key].config
        assert cfg["ppo"]["lr"] == CALIBRATED_PPO["lr"] and cfg["policy_kwargs"] == CALIBRATED_POLICIES["flat"], key
        assert cfg["env_kwargs"] == {}, key


def test_a_scales_transfer_settings_reach_its_transfers_alone_and_name_them():
    """``Scale.transfer_ppo`` and ``transfer_kwargs`` (by hatrl transfer method) set the PPO and kwargs of every
    transfer by that method, under a method spec's own kwargs (hat-keep's kept gating, a period arm's P), and of
    no pretraining, no Scratch run and no transfer by another method; the settings name the job (a run of other
    settings is another job); the standard scale reads them from the standard preset's transfer tables."""
    from dataclasses import replace

    from hatrl.experiments.jobs import ppo_tag
    from hatrl.experiments.scales import CALIBRATED_PPO, STANDARD, TRANSFER_KWARGS, TRANSFER_PPO
    from hatrl.presets import preset

    std = get_scale("standard")
    table = preset("standard").get("transfer", {})
    assert std is get_scale(STANDARD)
    assert std.transfer_ppo == TRANSFER_PPO == {m: t["ppo"] for m, t in table.items() if t.get("ppo")}
    assert std.transfer_kwargs == TRANSFER_KWARGS == {m: t["method"] for m, t in table.items() if t.get("method")}
    sc = replace(std, transfer_ppo={"hat": {"group_lr": {"gating": 2e-4}}, "finetune": {"lr": 6e-5}},
                 transfer_kwargs={"hat": {"keep_critic": True}})
    graph, _ = plan(get_experiments("comparison"), sc, methods=("hat", "hat-keep", "mcp", "finetune", "scratch"),
                    tasks=("TransAntContinuousGoal",))
    plan(get_experiments("period"), sc, graph=graph)
    jobs = {j.id: j for j in graph.jobs.values() if j.config and j.id.endswith("/seed0")}
    tr = {i: j for i, j in jobs.items() if i.startswith("runs/transfer/")}
    hat = [j for j in tr.values() if j.config["method"] == "hat"]
    assert len(hat) == 7  # HAT (the period's P = 5 updates too: one job), hat-keep, P = 1 and 20; 1, 5, 20 steps
    assert sum(j.config["method_kwargs"].get("period_unit") == "step" for j in hat) == 3
    for j in hat:
        assert j.config["ppo"]["group_lr"] == {"gating": 2e-4} and j.config["ppo"]["lr"] == CALIBRATED_PPO["lr"]
        assert j.config["method_kwargs"]["keep_critic"] is True, j.id
        assert "keep_critictrue" in j.id and "-group_lr.gating0.0002" in j.id, j.id
    keep = [j for j in hat if j.config["method_kwargs"]["keep_gating"]]
    assert len(keep) == 1 and keep[0].config["method_kwargs"]["keep_goal_norm"] is True  # the spec's kwargs too
    assert {j.config["method_kwargs"]["period"] for j in hat} == {1, 5, 20}  # the period arm's own P wins
    ft = [j for j in tr.values() if j.config["method"] == "finetune"]
    assert len(ft) == 1 and ft[0].config["ppo"]["lr"] == 6e-5 and "/finetune-lr6e-05/" in ft[0].id
    mcp = [j for j in tr.values() if j.config["method"] == "mcp"]
    assert len(mcp) == 1 and mcp[0].config["ppo"]["group_lr"] == {} and not mcp[0].config["method_kwargs"][
        "keep_critic"]
    for i, j in jobs.items():  # the pretrainings and Scratch: the scale's PPO, no transfer kwargs
        if not i.startswith("runs/transfer/"):
            assert j.config["ppo"]["group_lr"] == {} and j.config["ppo"]["lr"] == CALIBRATED_PPO["lr"], i
    bare, _ = plan(get_experiments("comparison"), replace(std, transfer_ppo={}, transfer_kwargs={}),
                   methods=("hat",), tasks=("TransAntContinuousGoal",))
    old = [i for i in bare.jobs if i.startswith("runs/transfer/")]
    assert old and all(i.startswith("runs/transfer/TransAntContinuousGoal/hat/1M/from-") for i in old)  # no tag
    assert ppo_tag({}) == "" and ppo_tag({"lr": 6e-5, "group_lr": {"gating": 2e-4, "critic": 1e-4}}) == \
        "-group_lr.critic0.0001-group_lr.gating0.0002-lr6e-05"


def test_mlsh_masters_live_as_many_env_steps_at_every_scale():
    """MLSH's schedule is counted in updates of ~2000 env steps: at the standard scale's 512-step updates its
    pretraining gets 4x the updates per master (80 + 120), the quick scale keeps MLSH's own 20 + 30, and both give a
    master the same env steps before its reset."""
    from hatrl.experiments.scales import mlsh_schedule
    from hatrl.methods.mlsh import METHOD_KWARGS

    assert mlsh_schedule(2048) == {"warmup_updates": METHOD_KWARGS["warmup_updates"],
                                   "joint_updates": METHOD_KWARGS["joint_updates"]}
    assert mlsh_schedule(512) == {"warmup_updates": 80, "joint_updates": 120}
    assert mlsh_schedule(100_000) == {"warmup_updates": 0, "joint_updates": 1}
    with pytest.raises(ValueError, match="n_steps"):
        mlsh_schedule(0)
    lifetimes = set()
    for name in ("quick", "standard-v1", "standard-v2"):
        graph, _ = plan(get_experiments("comparison"), get_scale(name), methods=("mlsh",),
                        tasks=("TransAntContinuousGoal",))
        (pre,) = [j for j in graph.jobs.values() if j.id.startswith("runs/pretrain/") and j.id.endswith("/seed0")]
        mk, n = pre.config["method_kwargs"], pre.config["ppo"]["n_steps"] * pre.config["n_envs"]  # per update
        lifetimes.add((mk["warmup_updates"] + mk["joint_updates"]) * n)
        assert ("warmup_updates80" in pre.id) == name.startswith("standard"), pre.id
    assert lifetimes == {50 * 2048}


def test_policy_kwargs_of_a_spec_reach_its_runs_and_name_them():
    graph, _ = plan(get_experiments("comparison"), get_scale("quick"), methods=CORE,
                    tasks=("TransAntContinuousGoal",))
    tag = f"-log_std_init{PAPER_METHODS['finetune'].policy_kwargs['log_std_init']:g}"
    pre = graph.jobs[f"runs/pretrain/AntContinuousGoal/gaussian{tag}/300k/seed0"]
    scratch = graph.jobs[f"runs/scratch/TransAntContinuousGoal/gaussian{tag}/200k/seed0"]
    fine = next(j for j in graph.jobs.values() if j.init_from == pre.id)
    assert f"from-AntContinuousGoal.gaussian{tag}.300k" in fine.id
    for j in (pre, scratch, fine):
        assert j.config["policy_kwargs"] == {"log_std_init": PAPER_METHODS["finetune"].policy_kwargs["log_std_init"]}
    hat = graph.jobs["runs/pretrain/AntContinuousGoal/hat/300k/seed0"]  # unchanged ids: nothing to tag
    assert hat.config["policy_kwargs"] == {}


def test_running_an_experiment_in_parts_accumulates_its_arms_in_the_manifest(tmp_path):
    import json
    from dataclasses import replace

    from hatrl.experiments.suite import fingerprints, write_manifests

    sc = get_scale("quick")
    exp = get_experiments("comparison")
    _, ant = plan(exp, sc, methods=("hat", "scratch"), tasks=("TransAntContinuousGoal",))
    _, walker = plan(exp, sc, methods=("hat",), tasks=("WalkerHalfSlope",))
    _, ant_again = plan(exp, sc, methods=("hat",), tasks=("TransAntContinuousGoal",))
    for m in (ant, walker, ant_again):
        write_manifests(tmp_path, m, fingerprints(exp, sc))
    got = json.loads((tmp_path / "experiments" / "comparison.json").read_text())
    arms = [(s["panel"], s["label"]) for s in got["series"]]
    whole = [(s["panel"], s["label"]) for s in plan(exp, sc)[1][0]["series"]]
    assert sorted(arms) == [("TransAntContinuousGoal", "HAT"), ("TransAntContinuousGoal", "Scratch"),
                            ("WalkerHalfSlope", "HAT")]  # planned again: replaced, not doubled
    assert arms == sorted(arms, key=whole.index)  # in the whole plan's order, not the order the parts ran in
    other = replace(sc, transfer_steps=sc.transfer_steps // 2)
    _, other_scale = plan(exp, other, methods=("hat",), tasks=("WalkerHalfSlope",))
    write_manifests(tmp_path, other_scale, fingerprints(exp, other, tmp_path))  # other runs: replaced
    got = json.loads((tmp_path / "experiments" / "comparison.json").read_text())
    assert [s["label"] for s in got["series"]] == ["HAT"]
    assert got["scale"]["transfer_steps"] == sc.transfer_steps // 2
    (tmp_path / "experiments" / "comparison.json").write_text("{not json")
    with pytest.raises(ConfigError, match="not a readable experiment manifest"):
        write_manifests(tmp_path, walker)


def test_a_manifest_written_before_scales_had_policy_and_method_kwargs_is_the_same_scale(tmp_path):
    """Manifests of the quick scale written before Scale.policy_kwargs and Scale.method_kwargs existed (e.g.
    results/quick) lack them: they are read as empty, the quick scale's, so running more arms accumulates."""
    import json

    from hatrl.experiments.suite import fingerprints, write_manifests

    exp, sc = get_experiments("comparison"), get_scale("quick")
    _, ant = plan(exp, sc, methods=("hat",), tasks=("TransAntContinuousGoal",))
    write_manifests(tmp_path, ant)
    f = tmp_path / "experiments" / "comparison.json"
    old = json.loads(f.read_text())
    del old["scale"]["policy_kwargs"], old["scale"]["method_kwargs"]
    for s in old["series"]:
        del s["fingerprint"]  # as written before arms had one
    f.write_text(json.dumps(old))
    _, walker = plan(exp, sc, methods=("hat",), tasks=("WalkerHalfSlope",))
    write_manifests(tmp_path, walker, fingerprints(exp, sc))
    assert len(json.loads(f.read_text())["series"]) == 2  # merged, not replaced
    std = get_scale("standard")
    _, walker_std = plan(exp, std, methods=("hat",), tasks=("WalkerHalfSlope",))
    write_manifests(tmp_path, walker_std, fingerprints(exp, std))  # another scale (its calibration differs)
    got = json.loads(f.read_text())["series"]
    assert len(got) == 1 and got[0]["fingerprint"] == walker_std[0]["series"][0]["fingerprint"]


def test_a_scales_n_envs_goes_into_every_runs_config_and_its_identity(tmp_path):
    """Scale.n_envs reaches every job's config (its update: n_steps x n_envs env steps); a manifest written before
    the field existed reads as 1 envs, so its arms stay beside a 1-env plan's and go for an 8-env plan."""
    import json
    from dataclasses import replace

    from hatrl.experiments.suite import fingerprints, write_manifests

    exp, sc = get_experiments("comparison"), get_scale("quick")
    graph, _ = plan(exp, replace(sc, n_envs=8, n_steps=256), methods=("hat",), tasks=("TransAntContinuousGoal",))
    assert {j.config["n_envs"] for j in graph.jobs.values() if j.config} == {8}
    assert {j.config["ppo"]["n_steps"] for j in graph.jobs.values() if j.config} == {256}
    graph1, ant = plan(exp, sc, methods=("hat",), tasks=("TransAntContinuousGoal",))
    assert {j.config["n_envs"] for j in graph1.jobs.values() if j.config} == {1}
    write_manifests(tmp_path, ant)
    f = tmp_path / "experiments" / "comparison.json"
    old = json.loads(f.read_text())
    del old["scale"]["n_envs"]
    for s in old["series"]:
        del s["fingerprint"]  # as written before arms had one: kept only if the scale is the same
    f.write_text(json.dumps(old))
    _, walker = plan(exp, sc, methods=("hat",), tasks=("WalkerHalfSlope",))
    write_manifests(tmp_path, walker, fingerprints(exp, sc))
    assert len(json.loads(f.read_text())["series"]) == 2  # the same scale: merged
    f.write_text(json.dumps(old))
    eight = replace(sc, n_envs=8)
    _, walker8 = plan(exp, eight, methods=("hat",), tasks=("WalkerHalfSlope",))
    write_manifests(tmp_path, walker8, fingerprints(exp, eight))
    assert len(json.loads(f.read_text())["series"]) == 1  # another scale: the old arm is dropped
    with pytest.raises(ConfigError, match="n_envs must be >= 1"):
        replace(sc, n_envs=0)


def test_a_changed_setting_drops_the_arms_it_changes_and_keeps_the_others(tmp_path):
    """Arms accumulate across runs in parts while the scale plans the same runs for them; a setting changed in
    between (here MLSH's schedule, as on 2026-12-19) drops the arms whose runs it changes, not every arm."""
    import json
    from dataclasses import replace

    from hatrl.experiments.suite import fingerprints, write_manifests

    exp, sc = get_experiments("comparison"), get_scale("standard", seeds=1)
    before = replace(sc, method_kwargs={**sc.method_kwargs, "mlsh": {"warmup_updates": 20, "joint_updates": 30}})
    _, first = plan(exp, before, methods=("hat", "mcp", "mlsh"), tasks=("TransAntContinuousGoal",))
    write_manifests(tmp_path, first, fingerprints(exp, before))
    _, oc = plan(exp, sc, methods=("option-critic",), tasks=("TransAntContinuousGoal",))
    write_manifests(tmp_path, oc, fingerprints(exp, sc))
    got = json.loads((tmp_path / "experiments" / "comparison.json").read_text())
    assert sorted(s["label"] for s in got["series"]) == ["HAT", "MCP", "Option-Critic"]  # MLSH's runs changed
    _, mlsh = plan(exp, sc, methods=("mlsh",), tasks=("TransAntContinuousGoal",))
    write_manifests(tmp_path, mlsh, fingerprints(exp, sc))
    got = json.loads((tmp_path / "experiments" / "comparison.json").read_text())
    assert sorted(s["label"] for s in got["series"]) == ["HAT", "MCP", "MLSH", "Option-Critic"]
    assert "warmup_updates80" in next(s for s in got["series"] if s["label"] == "MLSH")["seeds"]["0"]["pretrain"]


def test_an_arm_of_fewer_seeds_stays_when_the_next_run_plans_more(tmp_path):
    """Seed 0 of every arm first (``--seeds 1``), then seeds 0-4 of some arms (the scale's 5): the arms not run
    again keep their one seed, as on 2026-12-20 (the whole-plan fingerprint of 5 seeds had dropped them); and
    the arms of five seeds stay when a later run plans one."""
    import json
    from dataclasses import replace

    from hatrl.experiments.suite import fingerprints, write_manifests

    exp = get_experiments("comparison")
    one, five = get_scale("standard", seeds=1), get_scale("standard")
    _, first = plan(exp, one, methods=("hat", "mcp", "scratch"), tasks=("TransAntContinuousGoal",))
    write_manifests(tmp_path, first, fingerprints(exp, one, tmp_path))
    _, more = plan(exp, five, methods=("mcp",), tasks=("TransAntContinuousGoal",))
    write_manifests(tmp_path, more, fingerprints(exp, five, tmp_path))
    f = tmp_path / "experiments" / "comparison.json"
    got = {s["label"]: len(s["seeds"]) for s in json.loads(f.read_text())["series"]}
    assert got == {"HAT": 1, "Scratch": 1, "MCP": 5}
    _, again = plan(exp, one, methods=("scratch",), tasks=("TransAntContinuousGoal",))
    write_manifests(tmp_path, again, fingerprints(exp, one, tmp_path))  # plans 1 seed: MCP's 5 are checked too
    got = {s["label"]: len(s["seeds"]) for s in json.loads(f.read_text())["series"]}
    assert got == {"HAT": 1, "Scratch": 1, "MCP": 5}
    changed = replace(five, transfer_steps=five.transfer_steps // 2)  # other runs for every arm
    _, hat = plan(exp, changed, methods=("hat",), tasks=("TransAntContinuousGoal",))
    write_manifests(tmp_path, hat, fingerprints(exp, changed, tmp_path))
    assert [s["label"] for s in json.loads(f.read_text())["series"]] == ["HAT"]


def test_a_variant_of_ours_runs_in_the_comparison_only_when_asked_for():
    from hatrl.experiments.specs import select_methods
    from hatrl.paper import VARIANT_METHODS

    comp = EXPERIMENTS["comparison"]
    assert "hat-keep" not in select_methods(comp, None)
    assert select_methods(comp, ("hat", "hat-keep")) == ("hat", "hat-keep")
    assert select_methods(EXPERIMENTS["period"], ("hat", "hat-keep")) == ("hat",)
    with pytest.raises(ConfigError, match="--methods hat-keep: a variant of ours that period does not run"):
        plan([EXPERIMENTS["period"]], get_scale("quick", seeds=1), methods=("hat", "hat-keep"))
    plan(list(EXPERIMENTS.values()), get_scale("quick", seeds=1), methods=("hat", "hat-keep"))  # `all`: one has it
    graph, manifests = plan([comp], get_scale("quick", seeds=1), methods=("hat-keep",),
                            tasks=("TransAntContinuousGoal",))
    tr = [j for j in graph.jobs.values() if j.id.startswith("runs/transfer/")]
    assert len(tr) == 1 and tr[0].config["method_kwargs"]["keep_gating"] is True
    assert tr[0].config["method_kwargs"]["keep_goal_norm"] is True
    assert [s["method"] for s in manifests[0]["series"]] == ["hat-keep"]
    assert VARIANT_METHODS["hat-keep"].pretrain == "hat"  # it shares HAT's pretraining
    assert any(j.startswith("runs/pretrain/AntContinuousGoal/hat") for j in graph.jobs)


def test_a_graph_restricted_to_seeds_keeps_the_jobs_those_seeds_need_in_order():
    from dataclasses import replace

    graph, _ = plan([toy_experiment()], TOY_SCALE)
    one = graph.restricted([1])
    assert list(one.jobs) == [j for j in graph.jobs if graph.jobs[j].seed == 1]  # the graph's order kept
    assert one.jobs and all(j.seed == 1 for j in one.jobs.values())
    assert len(graph.restricted([0, 1])) == len(graph) and len(graph.restricted([7])) == 0
    # every transfer starting from seed 0's pretraining: seed 1's transfers keep it (and nothing else of seed 0's)
    shared, _ = plan([toy_experiment()], replace(TOY_SCALE, pretrain_seed=0))
    kept = shared.restricted([1])
    pre = "runs/pretrain/Counter/gaussian/256/seed0"
    assert pre in kept.jobs and {j.seed for j in kept.jobs.values()} == {0, 1}
    assert [j for j in kept.jobs.values() if j.seed == 0] == [shared.jobs[pre]]
    assert all(d in kept.jobs for j in kept.jobs.values() for d in j.deps)


def test_a_graph_restricted_to_phases_keeps_their_jobs_their_rollouts_and_what_they_need():
    graph, _ = plan([EXPERIMENTS["comparison"]], get_scale("quick", seeds=2), methods=("hat", "scratch"),
                    tasks=("TransAntContinuousGoal",))
    phases = {jid: graph.phase(jid) for jid in graph.jobs}
    assert set(phases.values()) == {"pretrain", "transfer", "scratch"}
    for jid, job in graph.jobs.items():  # a rollout goes with the run it rolls out
        if job.kind == "rollout":
            assert phases[jid] == phases[job.rollout["run"]]
            assert ("evaluate-source" in jid) == (phases[jid] == "pretrain"), jid
    pre = graph.restricted(phases=["pretrain"])
    assert pre.jobs and {phases[j] for j in pre.jobs} == {"pretrain"}
    assert any(j.startswith("rollouts/evaluate-source/") for j in pre.jobs)  # the source evaluations come along
    assert [j for j in graph.jobs if phases[j] == "pretrain"] == list(pre.jobs)  # all of them, the graph's order
    tr = graph.restricted(phases=["transfer"])  # the transfers pull in the pretrainings they start from
    assert {phases[j] for j in tr.jobs} == {"transfer", "pretrain"}
    assert not any(j.startswith("rollouts/evaluate-source/") for j in tr.jobs)
    assert all(d in tr.jobs for j in tr.jobs.values() for d in j.deps)
    both = graph.restricted([1], ["pretrain"])
    assert both.jobs and all(j.seed == 1 and phases[jid] == "pretrain" for jid, j in both.jobs.items())
    assert len(graph.restricted(phases=["pretrain", "transfer", "scratch"])) == len(graph)
    assert len(graph.restricted()) == len(graph)


def test_only_phases_runs_the_pretrainings_alone_and_refuses_an_unknown_phase(tmp_path, capsys):
    for argv in (["experiment", "comparison", "--only-phases", "pretrain,eval", "--out", str(tmp_path / "r")],
                 ["experiment", "comparison", "--only-phases", ",", "--out", str(tmp_path / "r")]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err and "--only-phases" in err[-1] and "pretrain, transfer, scratch" in err[-1], err
    assert not (tmp_path / "r").exists()  # refused before anything is written
    assert main(["experiment", "comparison", "--scale", "quick", "--out", str(tmp_path / "r"), "--dry-run",
                 "--methods", "hat,scratch", "--tasks", "TransAntContinuousGoal", "--only-phases", "pretrain",
                 "--only-seeds", "1"]) == 0
    out = capsys.readouterr().out
    assert "(seeds 1) (pretrain only)" in out
    jobs = [ln.strip() for ln in out.splitlines() if ln.startswith("  runs/") or ln.startswith("  rollouts/")]
    assert jobs and all("/pretrain/" in j and j.endswith("seed1") for j in jobs), jobs


def test_only_seeds_out_of_range_or_not_numbers_is_one_clear_error(tmp_path, capsys):
    for argv in (["experiment", "comparison", "--seeds", "2", "--only-seeds", "2", "--out", str(tmp_path / "r")],
                 ["experiment", "comparison", "--only-seeds", ",", "--out", str(tmp_path / "r")],
                 ["experiment", "comparison", "--only-seeds", "three", "--out", str(tmp_path / "r")]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err and "--only-seeds" in err[-1], err
    assert not (tmp_path / "r").exists()  # refused before anything is written
    assert main(["experiment", "comparison", "--scale", "quick", "--out", str(tmp_path / "r"), "--dry-run",
                 "--methods", "hat", "--tasks", "TransAntContinuousGoal", "--only-seeds", "2"]) == 0
    out = capsys.readouterr().out
    assert "(seeds 2)" in out and "hat/300k/seed2" in out and "seed0" not in out and "seed1" not in out


# The arms of every committed manifest that plan today with the fingerprint they recorded. The others changed
# settings since (the tuned transfer settings: HAT, MCP, Finetune and hat-keep of the demo and of the 4-seed
# comparison at the pretraining's PPO; HAT's fresh gates started at the source's average blend: results/standard's
# HAT, whose runs are the hat-uniform arm's; Option-Critic's tuned transfer rate), and must not match.
COMMITTED_FINGERPRINTS = {
    "results/demo/experiments/demo.json": {"Scratch"},
    "results/standard/experiments/comparison.json": {"HAT", "MCP", "Finetune", "Scratch", "Option-Critic", "MLSH",
                                                     "HAT, source gating", "HAT, uniform fresh gates",
                                                     "Finetune, the pretraining's PPO"},
    "results/standard-pretraining-ppo/experiments/comparison.json": {"Scratch", "MLSH"},
}


def test_every_committed_manifest_plans_today_with_the_fingerprints_its_unchanged_arms_recorded():
    """Every committed manifest that records fingerprints (``results/*/experiments/*.json``), planned today at its
    scale: exactly the arms whose runs have not changed since it was written keep their fingerprints (and so their
    job ids, which the fingerprint hashes), so a sweep over other methods keeps them in the manifest. A config field
    added without an entry in jobs.LATER_FIELDS (its value that changes nothing), or one removed without an entry
    in jobs.REMOVED_FIELDS (the value every run recorded), fails here."""
    import json
    from pathlib import Path

    from hatrl.demo import DEMO_EXPERIMENT, demo_scale
    from hatrl.experiments.jobs import fingerprint_of
    from hatrl.experiments.suite import fingerprints

    root = Path(__file__).resolve().parents[2]
    found = {}
    for f in sorted(root.glob("results/*/experiments/*.json")):
        m = json.loads(f.read_text())
        if not any("fingerprint" in s for s in m["series"]):
            continue  # written before arms recorded one (results/quick): merged by scale, not by fingerprint
        demo = m["experiment"] == DEMO_EXPERIMENT.name
        exp = DEMO_EXPERIMENT if demo else EXPERIMENTS[m["experiment"]]
        now = fingerprints([exp], demo_scale() if demo else get_scale(m["scale"]["name"]), f.parents[1])[exp.name]
        found[str(f.relative_to(root))] = {
            s["label"] for s in m["series"]
            if (s["panel"], s["label"], s["x"]) in now and fingerprint_of(now[s["panel"], s["label"], s["x"]],
                                                                          list(s["seeds"])) == s["fingerprint"]}
    assert found == COMMITTED_FINGERPRINTS


def test_hat_uniform_runs_hats_transfer_with_uniform_fresh_gates_as_the_hat_runs_made_before_the_blend_start():
    """The standard scale starts HAT's fresh gates at the source's average blend; the variant plans them uniform,
    under the job ids and configs of the HAT runs results/standard holds from before; hat-keep (a kept gating) and
    MCP (whose fresh gating did not gain from the blend) keep theirs."""
    from pathlib import Path

    from hatrl.experiments.work import _same_config

    results = Path(__file__).resolve().parents[2] / "results/standard"
    graph, manifests = plan([EXPERIMENTS["comparison"]], get_scale("standard-v1"),
                            methods=("hat", "hat-uniform", "hat-keep", "mcp"), tasks=("TransAntContinuousGoal",))
    arms = {s["method"]: s for s in manifests[0]["series"]}
    job = {k: graph.jobs[arms[k]["seeds"]["0"]["run"]] for k in arms}
    assert job["hat"].config["method_kwargs"]["gating_start"] == "source-blend"
    assert "gating_startsource-blend" in job["hat"].id and job["hat"].id != job["hat-uniform"].id
    for k in ("hat-uniform", "hat-keep", "mcp"):
        assert job[k].config["method_kwargs"].get("gating_start", "uniform") == "uniform", k
        assert "gating_start" not in job[k].id, k
    for seed in ("0", "1", "2", "3"):
        for k in ("hat-uniform", "hat-keep", "mcp"):
            assert _same_config(graph.jobs[arms[k]["seeds"][seed]["run"]], results), (k, seed)


def test_finetune_base_runs_finetune_with_the_pretrainings_ppo_as_the_runs_made_before_the_transfer_settings():
    """The variant plans Finetune's transfer at the scale's own PPO (not its tuned transfer rate), under the job ids
    and configs of the Finetune runs results/standard holds from before the transfer settings existed."""
    from pathlib import Path

    from hatrl.experiments.work import _same_config

    results = Path(__file__).resolve().parents[2] / "results/standard"
    graph, manifests = plan([EXPERIMENTS["comparison"]], get_scale("standard-v1"),
                            methods=("finetune", "finetune-base"), tasks=("TransAntContinuousGoal",))
    arms = {s["method"]: s for s in manifests[0]["series"]}
    base, tuned = (graph.jobs[arms[k]["seeds"]["0"]["run"]] for k in ("finetune-base", "finetune"))
    assert base.config["ppo"]["lr"] == get_scale("standard-v1").ppo["lr"] == 2e-5
    assert tuned.config["ppo"]["lr"] == 6e-5 and base.id != tuned.id
    for seed in ("0", "1", "2", "3"):
        job = graph.jobs[arms["finetune-base"]["seeds"][seed]["run"]]
        assert job.id.startswith("runs/transfer/TransAntContinuousGoal/finetune/1M/") and _same_config(job, results)


def test_the_period_experiment_counts_p_in_updates_and_in_the_papers_gradient_steps():
    """The standard scale's period sweep: P = 1, 5, 20 in PPO updates (the jobs as before the units: P = 5 is the
    comparison's HAT transfer itself) and in minibatch gradient steps, each unit its own panel."""
    from dataclasses import replace

    sc = get_scale("standard", seeds=1)
    assert sc.period_units == ("update", "step")
    graph, manifests = plan([EXPERIMENTS["period"]], sc)
    series = manifests[0]["series"]
    panels = {s["panel"] for s in series}
    assert panels == {"TransAntContinuousGoal", "TransAntContinuousGoal, P in gradient steps"}
    steps = {s["x"]: s for s in series if "gradient steps" in s["panel"]}
    assert sorted(steps) == [1.0, 5.0, 20.0]
    tr = {j.id: j for j in graph.jobs.values() if j.id.startswith("runs/transfer/")}
    units = sorted((j.config["method_kwargs"].get("period_unit", "update"), j.config["method_kwargs"]["period"])
                   for j in tr.values())
    assert units == [("step", 1), ("step", 5), ("step", 20), ("update", 1), ("update", 5), ("update", 20)]
    updates_only, _ = plan([EXPERIMENTS["period"]], replace(sc, period_units=("update",)))
    assert {j for j in updates_only.jobs if j.startswith("runs/transfer/")} < set(tr)  # the update arms unchanged
    comparison, _ = plan([EXPERIMENTS["comparison"]], sc, methods=("hat",), tasks=("TransAntContinuousGoal",))
    assert {j for j in comparison.jobs if j.startswith("runs/transfer/")} < set(tr)  # P = 5: the comparison's run


def test_standard_v2_is_costed_at_its_own_rates():
    """The cost model prices standard-v2's runs at :data:`~hatrl.experiments.costs.V2_THROUGHPUT` (8 envs,
    minibatch 128, 5 epochs, the calibrated networks), standard-v1's as before; the walker's v2 runs (their own
    networks and epochs) are not v2-priced; the whole plan at v2 costs less than at v1."""
    from hatrl.experiments.costs import V2_THROUGHPUT, config_throughput, is_calibrated, is_v2
    from hatrl.experiments.jobs import est_seconds

    cost = {}
    for version in ("standard-v1", "standard-v2"):
        graph, _ = plan(get_experiments("comparison"), get_scale(version, 1))
        jobs = [j for j in graph.jobs.values() if j.config]
        ant = [j for j in jobs if "Ant" in j.config["task"]]
        walker = [j for j in jobs if "Walker" in j.config["task"]]
        assert ant and walker
        assert all(is_v2(j.config) is (version == "standard-v2") for j in ant)
        assert not any(is_v2(j.config) for j in walker)
        if version == "standard-v2":
            assert all(config_throughput(j.config) == V2_THROUGHPUT[j.config["method"]] for j in ant)
        else:
            assert all(is_calibrated(j.config) for j in ant)
        cost[version] = sum(est_seconds(j) for j in jobs)
    assert 0.4 < cost["standard-v2"] / cost["standard-v1"] < 0.8, cost
