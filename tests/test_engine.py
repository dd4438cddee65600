"""Engine correctness: determinism, bit-exact resume, frozen groups, non-finite detection, env snapshots."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from hatrl.algos.ppo import PPO
from hatrl.algos.schedules import Alternating, Fixed, Schedule
from hatrl.analysis.curves import read_progress
from hatrl.errors import NonFiniteError
from hatrl.runs import load_checkpoint
from hatrl.train import build, train
from hatrl.vec import final_skills, make_vector_env, restore_envs, skill_key, snapshot_envs
from tests.conftest import tiny_config, train_interrupted


def _params(sd):
    return {k: v.clone() for k, v in sd.items()}


def _assert_same_params(a, b):
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_same_seed_same_parameters(tmp_path):
    cfg = tiny_config(total_steps=64 * 3)
    a = load_checkpoint(train(cfg, tmp_path / "a", progress=False))["engine"]["policy"]
    b = load_checkpoint(train(cfg, tmp_path / "b", progress=False))["engine"]["policy"]
    _assert_same_params(a, b)
    c = load_checkpoint(train(tiny_config(total_steps=64 * 3, seed=1), tmp_path / "c", progress=False))
    assert not torch.equal(a["log_std"], c["engine"]["policy"]["log_std"]) or any(
        not torch.equal(a[k], c["engine"]["policy"][k]) for k in a)


SKILL_ANT = {"max_episode_steps": 12, "goal_radius": 1.0, "reach_radius": 0.99}
"""Short ant episodes with goals within reach: many episode ends, goal counts that vary (``episode_skill_mean``)."""


@pytest.mark.parametrize("task,n_envs", [("InvertedPendulum-v5", 2), ("hatrl_test/DictCounter-v0", 2),
                                         ("hatrl/AntContinuousGoal-v0", 2)])
def test_resume_equals_uninterrupted(tmp_path, monkeypatch, task, n_envs):
    """Stop a run after 3 of 6 updates (checkpoint every 2, so update 3 is recomputed), resume: identical (the
    progress rows too: the ant's logs its skill, ``episode_skill_mean``, from the episodes the checkpoint kept)."""
    cfg = tiny_config(task, total_steps=64 * n_envs * 6, n_envs=n_envs, checkpoint_every=2,
                      env_kwargs=SKILL_ANT if task.startswith("hatrl/Ant") else {})
    full = train(cfg, tmp_path / "full", progress=False)

    train_interrupted(cfg, tmp_path / "cut", monkeypatch, after=3)
    assert load_checkpoint(tmp_path / "cut")["engine"]["counters"]["update_idx"] == 2
    train(cfg, tmp_path / "cut", resume=True, progress=False)

    a, b = load_checkpoint(full)["engine"], load_checkpoint(tmp_path / "cut")["engine"]
    _assert_same_params(a["policy"], b["policy"])
    assert a["counters"] == b["counters"]
    np.testing.assert_array_equal(a["obs_norm"][next(iter(a["obs_norm"]))]["mean"],
                                  b["obs_norm"][next(iter(b["obs_norm"]))]["mean"])
    rows_a = (full / "progress.csv").read_text().splitlines()
    rows_b = (tmp_path / "cut" / "progress.csv").read_text().splitlines()
    assert len(rows_a) == len(rows_b) == 7  # header + 6 updates, no duplicated rows after the resume
    strip = lambda rows: [",".join(r.split(",")[:-3]) for r in rows]  # noqa: E731 (drop time columns)
    assert strip(rows_a) == strip(rows_b)
    if task.startswith("hatrl/Ant"):
        skill = read_progress(full)["episode_skill_mean"]
        assert np.isfinite(skill[1:]).all() and len(set(skill[1:])) > 1
        np.testing.assert_array_equal(skill, read_progress(tmp_path / "cut")["episode_skill_mean"])


def _one_update(schedule, warm_updates=0, kernels="numpy"):
    cfg = tiny_config(total_steps=64 * 8, ppo={"kernels": kernels})  # closed-form gradients, or autograd
    engine, envs = build(cfg)
    engine.reset(0)
    for _ in range(warm_updates):  # train everything first so that Adam holds moments for every group
        engine.iterate()
    engine.schedule = schedule
    before = {n: p.detach().clone() for n, p in engine.policy.named_parameters()}
    adam_before = {id(p): {k: v.clone() if torch.is_tensor(v) else v for k, v in engine.optimizer.state[p].items()}
                   for p in engine.policy.parameters() if p in engine.optimizer.state}
    engine.iterate()
    envs.close()
    return engine, before, adam_before


@pytest.mark.parametrize("kernels", ["numpy", "torch"])
@pytest.mark.parametrize("warm", [0, 1])
def test_frozen_group_is_bit_identical_including_adam_state(warm, kernels):
    engine, before, adam_before = _one_update(Fixed(("critic",)), warm_updates=warm, kernels=kernels)
    actor = {id(p) for p in engine.groups["actor"]}
    changed_critic = False
    for n, p in engine.policy.named_parameters():
        if id(p) in actor:
            assert torch.equal(p, before[n]), f"frozen {n} moved"
            st = engine.optimizer.state.get(p, {})
            if warm:
                for k, v in adam_before[id(p)].items():
                    assert torch.equal(st[k], v) if torch.is_tensor(v) else st[k] == v, f"Adam {k} of {n} moved"
            else:
                assert not st, f"Adam created state for frozen {n}"
            assert p.grad is None, f"frozen {n} holds a gradient"
        else:
            changed_critic |= not torch.equal(p, before[n])
    assert changed_critic, "the trained group did not change"
    assert all(p.requires_grad for p in engine.policy.parameters()), "requires_grad not restored"


def test_alternating_schedule_phases():
    s = Alternating(period=2, phases=(("gating", "critic"), ("primitives", "critic")), names=("gating", "prims"))
    groups = ["primitives", "gating", "critic"]
    assert [s.phase(u) for u in range(6)] == ["gating", "gating", "prims", "prims", "gating", "gating"]
    assert s.trainable(2, groups) == {"primitives", "critic"}
    with pytest.raises(ValueError, match="lacks"):
        Fixed(("nope",)).trainable(0, groups)
    with pytest.raises(ValueError, match="period"):
        Alternating(period=0, phases=(("a",),))


def test_non_finite_parameter_is_reported_and_stops():
    cfg = tiny_config()
    engine, envs = build(cfg)
    engine.reset(0)
    with torch.no_grad():
        engine.policy.mean_net.layers[0].weight[0, 0] = float("nan")
    with pytest.raises(NonFiniteError, match="non-finite loss"):
        engine.iterate()
    envs.close()


def test_non_finite_observation_keeps_last_good_checkpoint(tmp_path):
    # NaN appears at the 200th env step: updates 1-3 (64 steps each) finish and are checkpointed first.
    cfg = tiny_config("hatrl_test/Counter-v0", env_kwargs={"nan_at": 200}, total_steps=64 * 6)
    with pytest.raises(NonFiniteError, match=r"non-finite observation.*last good checkpoint \(update 3\)"):
        train(cfg, tmp_path / "run", progress=False)
    assert load_checkpoint(tmp_path / "run")["engine"]["counters"]["update_idx"] == 3


def test_env_snapshot_round_trip_mujoco():
    envs = make_vector_env("HalfCheetah-v5", 2, "sync")
    envs.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(7):
        envs.step(rng.uniform(-1, 1, (2, 6)))
    snap = snapshot_envs(envs)
    other = make_vector_env("HalfCheetah-v5", 2, "sync")
    other.reset(seed=99)
    restore_envs(other, snap)
    for _ in range(20):
        a = rng.uniform(-1, 1, (2, 6))
        o1, r1, *_ = envs.step(a)
        o2, r2, *_ = other.step(a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
    envs.close()
    other.close()


def test_async_and_sync_vector_envs_give_the_same_rollout():
    out = []
    for vector in ("sync", "async"):
        cfg = tiny_config("InvertedPendulum-v5", n_envs=2, vector=vector)
        engine, envs = build(cfg)
        engine.reset(0)
        out.append(engine.collect().returns)
        envs.close()
    torch.testing.assert_close(out[0], out[1], rtol=0, atol=0)


def test_parameter_groups_must_cover_and_be_disjoint():
    from hatrl.policies.gaussian import GaussianPolicy

    class Bad(GaussianPolicy):
        def parameter_groups(self):
            return {"actor": list(self.mean_net.parameters())}

    envs = make_vector_env("InvertedPendulum-v5", 1)
    with pytest.raises(ValueError, match="in no group"):
        PPO(tiny_config().ppo, Bad(envs.single_observation_space, envs.single_action_space), envs, Schedule(),
            num_updates=1)
    envs.close()


def test_direct_fused_adam_step_is_bit_identical_to_optimizer_step():
    from hatrl.kernels.optim import adam_step, fast_adam_ok

    def make():
        torch.manual_seed(0)
        return [torch.nn.Parameter(torch.randn(4, 3)), torch.nn.Parameter(torch.randn(3)),
                torch.nn.Parameter(torch.randn(2))]

    ref, fast = make(), make()
    o_ref = torch.optim.Adam(ref, lr=1e-2, eps=1e-5, fused=True)
    o_fast = torch.optim.Adam(fast, lr=1e-2, eps=1e-5, fused=True)
    assert fast_adam_ok(o_fast)
    for step in range(6):
        for ps, opt, direct in ((ref, o_ref, False), (fast, o_fast, True)):
            for q in ps:
                q.grad = None
            # the last parameter gets a gradient only from step 3 on (its first step initializes its state)
            loss = (ps[0].sum(0) * ps[1]).pow(2).sum() + (ps[2].pow(3).sum() if step >= 3 else 0.0)
            loss.backward()
            if direct:
                adam_step(opt, ps, fast=True)
            else:
                opt.step()
        for a, b in zip(ref, fast, strict=True):
            assert torch.equal(a, b)
    assert str(o_ref.state_dict()) == str(o_fast.state_dict())
    o_ref.param_groups[0]["amsgrad"] = True  # options the direct call does not implement: opt.step() instead
    assert not fast_adam_ok(o_ref)


@pytest.mark.parametrize("n_envs", [1, 2])
@pytest.mark.parametrize("task", ["hatrl/AntContinuousGoal-v0", "Hopper-v5"])  # a Dict and a Box observation
def test_training_vector_env_equals_gymnasiums_sync_env_except_for_the_info(n_envs, task):
    from hatrl.vec import FinalObsSyncVectorEnv

    kw = {"max_episode_steps": 15}  # truncations, besides falls (terminations) under random actions
    full = make_vector_env(task, n_envs, env_kwargs=kw)
    lean = make_vector_env(task, n_envs, env_kwargs=kw, full_info=False)
    assert isinstance(lean, FinalObsSyncVectorEnv) and not isinstance(full, FinalObsSyncVectorEnv)
    assert lean._one_box_env == (n_envs == 1)  # one env: the direct path
    o1, _ = full.reset(seed=3)
    o2, _ = lean.reset(seed=3)
    rng = np.random.default_rng(0)
    ends = 0
    keys = list(o1) if isinstance(o1, dict) else [None]
    pick = lambda o, k: o if k is None else o[k]  # noqa: E731
    for _ in range(80):
        a = rng.uniform(-1, 1, (n_envs, full.single_action_space.shape[0])).astype(np.float32)
        o1, r1, te1, tr1, i1 = full.step(a)
        o2, r2, te2, tr2, i2 = lean.step(a)
        for k in keys:
            np.testing.assert_array_equal(pick(o1, k), pick(o2, k))
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(te1, te2)
        np.testing.assert_array_equal(tr1, tr2)
        end = te1 | tr1
        ends += int(end.sum())
        assert set(i2) <= {"final_obs", "_final_obs", "final_info", "_final_info"}
        for i in np.flatnonzero(end):
            for k in keys:
                np.testing.assert_array_equal(pick(i1["final_obs"][i], k), pick(i2["final_obs"][i], k))
        # the task's skill at each ended episode's last step, as the full info has it (a task without: nothing)
        assert final_skills(i2, skill_key(lean)) == final_skills(i1, skill_key(full))
        if end.any() and skill_key(lean) is not None:
            assert set(i2["final_info"]) == {"goals_reached", "_goals_reached"}
    assert ends >= n_envs * 4  # the comparison went through several autoresets
    expected = "goals_reached" if task.startswith("hatrl/") else None
    assert skill_key(lean) == skill_key(full) == expected
    a, s = make_vector_env(task, 2, vector="async", env_kwargs=kw), make_vector_env(task, 2, env_kwargs=kw)
    assert skill_key(a) == expected
    a.reset(seed=5)
    s.reset(seed=5)
    seen = 0
    for _ in range(40):  # the async env's skill at each episode end, as the sync env's
        act = rng.uniform(-1, 1, (2, a.single_action_space.shape[0])).astype(np.float32)
        ia, is_ = a.step(act)[4], s.step(act)[4]
        assert final_skills(ia, skill_key(a)) == final_skills(is_, skill_key(s))
        seen += len(final_skills(ia, skill_key(a)))
    assert seen >= 4 or expected is None
    a.close()
    s.close()
    full.close()
    lean.close()


@pytest.mark.parametrize("max_norm", [0.05, 1e6])
def test_grad_clipping_matches_torch(max_norm):
    from hatrl.kernels.optim import clip_grad_norm

    torch.manual_seed(0)
    a = [torch.nn.Parameter(torch.randn(s)) for s in ((5, 3), (3,), (2, 2))]
    b = [torch.nn.Parameter(q.detach().clone()) for q in a]
    for ps in (a, b):
        for q in ps:
            q.grad = torch.randn(q.shape, generator=torch.Generator().manual_seed(q.numel()))
    a[2].grad = None  # a parameter without a gradient is skipped
    b[2].grad = None
    norm = clip_grad_norm(a, max_norm)
    ref = torch.nn.utils.clip_grad_norm_([q for q in b if q.grad is not None], max_norm)
    assert norm == pytest.approx(float(ref), rel=1e-6)
    for x, y in zip(a[:2], b[:2], strict=True):
        torch.testing.assert_close(x.grad, y.grad, rtol=1e-6, atol=0)
    if max_norm > 1e5:  # not clipped: untouched
        assert all(torch.equal(x.grad, y.grad) for x, y in zip(a[:2], b[:2], strict=True))


_HASH_SEED_RUN = """
import sys
sys.path.insert(0, {root!r})
from tests.conftest import tiny_config
from tests.test_hat_transfer import SMALL
from hatrl.train import train
cfg = tiny_config("hatrl_test/DictCounter-v0", method="hat", policy_kwargs=SMALL, total_steps=64 * 3,
                  ppo=dict(max_grad_norm=1e-3))  # the clip acts in every minibatch: the norm's rounding counts
train(cfg, sys.argv[1], progress=False)
"""


def test_same_seed_same_parameters_in_processes_with_different_hash_seeds(tmp_path):
    """A set of group names iterates in an order that depends on PYTHONHASHSEED; the engine must not let that
    order into the arithmetic (it did: HAT's gradient norm summed its groups in set order, and two processes
    with the same seed gave different runs after one update)."""
    root = str(Path(__file__).resolve().parents[1])
    code = _HASH_SEED_RUN.format(root=root)
    runs = []
    for h in ("0", "1", "2", "3", "4"):
        d = tmp_path / f"h{h}"
        subprocess.run([sys.executable, "-c", code, str(d)], check=True, cwd=root,
                       env={**os.environ, "PYTHONHASHSEED": h})
        runs.append(load_checkpoint(d)["engine"]["policy"])
    for other in runs[1:]:
        _assert_same_params(runs[0], other)


def test_config_json_records_the_versions_and_every_resume_under_other_versions(tmp_path, monkeypatch):
    import importlib.metadata as md
    import json
    import platform

    from hatrl import runs

    cfg = tiny_config(total_steps=64 * 2)
    run = tmp_path / "r"
    train(cfg, run, progress=False)
    meta = json.loads((run / "config.json").read_text())
    assert meta["versions"] == {"python": platform.python_version(), "torch": md.version("torch"),
                                "numpy": md.version("numpy"), "mujoco": md.version("mujoco"),
                                "gymnasium": md.version("gymnasium")}
    train(cfg, run, progress=False, resume=True)  # same versions: nothing recorded
    assert "resumed_with" not in json.loads((run / "config.json").read_text())
    other = {**meta["versions"], "mujoco": "9.9.9"}
    monkeypatch.setattr(runs, "versions", lambda: other)
    train(cfg, run, progress=False, resume=True)
    meta2 = json.loads((run / "config.json").read_text())
    assert meta2["versions"] == meta["versions"] and [r["versions"] for r in meta2["resumed_with"]] == [other]
    assert meta2["config"] == meta["config"]


def test_lean_vector_env_falls_back_to_gymnasiums_on_a_gymnasium_without_its_internals(tmp_path, monkeypatch):
    from gymnasium.vector import SyncVectorEnv

    from hatrl.vec import FinalObsSyncVectorEnv

    cfg = tiny_config("hatrl/AntContinuousGoal-v0", total_steps=64 * 2, n_envs=2)
    lean = load_checkpoint(train(cfg, tmp_path / "lean", progress=False))["engine"]["policy"]
    monkeypatch.setattr(FinalObsSyncVectorEnv, "INTERNALS", (*FinalObsSyncVectorEnv.INTERNALS, "_gone_in_2027"))
    envs = make_vector_env("hatrl/AntContinuousGoal-v0", 2, full_info=False)
    assert type(envs) is SyncVectorEnv
    envs.close()
    plain = load_checkpoint(train(cfg, tmp_path / "plain", progress=False))["engine"]["policy"]
    _assert_same_params(lean, plain)


def _evals(run):
    import json
    rows = [json.loads(ln) for ln in (run / "evals.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k not in ("wall_s", "time")} for r in rows]


@pytest.mark.parametrize("method", ["gaussian", "hat"])
def test_periodic_evaluation_leaves_training_bit_identical_and_resumes_with_it(tmp_path, monkeypatch, method):
    task = "hatrl/AntContinuousGoal-v0"
    kw = dict(method=method, total_steps=64 * 5, checkpoint_every=2, env_kwargs={"max_episode_steps": 20})
    plain = load_checkpoint(train(tiny_config(task, **kw), tmp_path / "plain", progress=False))
    cfg = tiny_config(task, eval_every=2, eval_episodes=2, **kw)
    full = train(cfg, tmp_path / "full", progress=False)
    _assert_same_params(plain["engine"]["policy"], load_checkpoint(full)["engine"]["policy"])
    evals = _evals(full)
    assert [e["update"] for e in evals] == [2, 4, 5] and [e["env_steps"] for e in evals] == [128, 256, 320]
    assert all(len(e["returns"]) == 2 and "goals_reached" in e["info_at_end_mean"]
               and "reward_progress" in e["reward_terms_mean"] for e in evals)

    train_interrupted(cfg, tmp_path / "cut", monkeypatch, after=3)
    assert [e["update"] for e in _evals(tmp_path / "cut")] == [2]
    train(cfg, tmp_path / "cut", progress=False, resume=True)
    assert _evals(tmp_path / "cut") == evals


def test_norm_obs_keys_normalizes_only_those_keys_and_bad_keys_are_refused(tmp_path, capsys):
    """``--norm-obs-keys state``: the rollout's goal is the env's own (its statistics never move), the state is
    normalized exactly as with every key; an unknown key or a Box task's key is one clear error, nothing written."""
    from hatrl.cli import main
    from hatrl.errors import ConfigError
    from hatrl.train import build

    cfg = tiny_config("hatrl_test/DictCounter-v0", ppo={"norm_obs_keys": "state"})
    ref = tiny_config("hatrl_test/DictCounter-v0")
    (eng, envs), (eng_ref, envs_ref) = build(cfg), build(ref)
    try:
        for e in (eng, eng_ref):
            e.reset(0)
            e.collect()
        raw, _ = envs.reset(seed=1)
        np.testing.assert_array_equal(eng.obs_norm.normalize(raw)["goal"], raw["goal"].astype(np.float32))
        assert eng.obs_norm.stats["goal"].count < 1
        assert eng.obs_norm.stats["state"].count == eng_ref.obs_norm.stats["state"].count > 1
        np.testing.assert_array_equal(eng.obs_norm.stats["state"].mean, eng_ref.obs_norm.stats["state"].mean)
    finally:
        envs.close()
        envs_ref.close()
    with pytest.raises(ConfigError, match="--norm-obs-keys 'terrain'.*'goal', 'state'"):
        build(tiny_config("hatrl_test/DictCounter-v0", ppo={"norm_obs_keys": "terrain"}))
    with pytest.raises(ConfigError, match="all or comma-separated"):
        tiny_config("hatrl_test/DictCounter-v0", ppo={"norm_obs_keys": "all,state"})
    code = main(["train", "--task", "hatrl_test/Counter-v0", "--norm-obs-keys", "state", "--steps", "64",
                 "--n-steps", "64", "--quiet", "--out", str(tmp_path / "box")])
    assert code == 2 and "Box" in capsys.readouterr().err and not (tmp_path / "box").exists()


def test_a_run_computes_on_its_torch_threads_in_torch_and_in_numpys_blas(tmp_path):
    """Numpy's OpenBLAS starts one thread per core; every run sets it, and torch, to ``torch_threads`` (the sweep's
    jobs were 3-4x slower in their numpy update without it: hatrl.threads)."""
    from threadpoolctl import threadpool_info, threadpool_limits

    blas = lambda: {p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"}  # noqa: E731
    before = threadpool_limits(limits=2, user_api="blas")
    threads = torch.get_num_threads()
    try:
        assert blas() == {2}
        train(tiny_config(total_steps=64), tmp_path / "run", progress=False)
        assert blas() == {1} and torch.get_num_threads() == 1
    finally:
        before.restore_original_limits()
        torch.set_num_threads(threads)


@pytest.mark.parametrize("full_info", [True, False])
def test_progress_logs_the_tasks_skill_at_the_last_ten_episode_ends(full_info):
    """``episode_skill_mean``: the mean of the task's skill entry (the ant's goals reached) at the last 10 episodes'
    last steps, as the full info reports them; the same through the lean training env; none for a task without."""
    kw = {"max_episode_steps": 12, "goal_radius": 1.0, "reach_radius": 0.99}  # goals within reach: counts vary
    cfg = tiny_config("hatrl/AntContinuousGoal-v0", n_envs=2, env_kwargs=kw)
    engine, envs = build(cfg, full_info=full_info)
    seen: list[float] = []
    step = envs.step

    def recording(actions):
        out = step(actions)
        if full_info:
            assert final_skills(out[4], "goals_reached") or not (out[2] | out[3]).any()
        ends = np.flatnonzero(out[2] | out[3])
        seen.extend(float(out[4]["final_info"]["goals_reached"][i]) for i in ends)
        return out

    envs.step = recording
    engine.reset(0)
    rows = [engine.iterate() for _ in range(2)]
    envs.close()
    assert len(seen) >= 10 and len(set(seen)) > 1
    assert rows[-1]["rollout/episode_skill_mean"] == pytest.approx(np.mean(seen[-10:]))
    assert engine.state_dict()["episode_stats"]["recent_skills"] == seen[-10:]
    pend, penvs = build(tiny_config())  # InvertedPendulum-v5 names no skill: no column
    pend.reset(0)
    assert pend.skill_key is None and "rollout/episode_skill_mean" not in pend.iterate()
    penvs.close()


def test_a_run_resumed_by_a_hatrl_that_logs_more_columns_keeps_them(tmp_path, monkeypatch):
    """A run started before ``episode_skill_mean`` existed (its progress.csv without the column) and resumed now:
    progress.csv is widened once, the earlier rows' new cells empty (NaN), every later row has the skill; nothing
    of the earlier rows is lost."""
    cfg = tiny_config("hatrl/AntContinuousGoal-v0", total_steps=64 * 2 * 6, n_envs=2, checkpoint_every=2,
                      env_kwargs=SKILL_ANT)
    orig = PPO.iterate

    def older(self):  # the row an older hatrl logged
        row = orig(self)
        row.pop("rollout/episode_skill_mean")
        return row

    monkeypatch.setattr(PPO, "iterate", older)
    train_interrupted(cfg, tmp_path / "run", monkeypatch, after=3)
    monkeypatch.setattr(PPO, "iterate", orig)
    before = read_progress(tmp_path / "run")
    assert "episode_skill_mean" not in before and len(before["update"]) == 3
    train(cfg, tmp_path / "run", resume=True, progress=False)
    after = read_progress(tmp_path / "run")
    assert list(after["update"]) == [1, 2, 3, 4, 5, 6]  # update 3 recomputed from the checkpoint at 2
    np.testing.assert_array_equal(after["episode_return_mean"][:2], before["episode_return_mean"][:2])
    assert np.isnan(after["episode_skill_mean"][:2]).all() and np.isfinite(after["episode_skill_mean"][2:]).all()
