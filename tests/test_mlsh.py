"""MLSH: the master acts exactly every N steps and its reward is the macro sum, macro-step GAE by hand, the
pretraining schedule (warmup, joint, master resets) and the frozen transfer, through the engine and the CLI."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from hatrl.algos.option_losses import macro_gae
from hatrl.cli import main
from hatrl.methods.mlsh import MLSHSchedule
from hatrl.policies.mlsh import MLSHPolicy
from hatrl.runs import load_checkpoint
from hatrl.train import build, train
from hatrl.transfer import init_transfer
from tests.conftest import tiny_config, train_interrupted

TINY = ["--n-steps", "64", "--n-epochs", "2", "--minibatch-size", "32", "--checkpoint-every", "1", "--quiet",
        "--tensorboard", "false"]
GROUPS = ["master", "subpolicies", "critic"]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _collect(n: int, **kw):
    """One rollout on DictCounter (5-step episodes, reward 1, obs["state"][0] = steps since the episode
    started) with raw observations and rewards, master period ``n``."""
    cfg = tiny_config("hatrl_test/DictCounter-v0", method="mlsh", n_envs=2, policy_kwargs={"macro_duration": n},
                      ppo={"norm_obs": False, "norm_reward": False}, **kw)
    engine, envs = build(cfg)
    engine.reset(0)
    batch = engine.collect()
    envs.close()
    T, N = cfg.ppo.n_steps, cfg.n_envs
    t_in_episode = batch.obs["state"][:, 0].reshape(T, N).round().long()
    return batch.extras_tn, t_in_episode


@pytest.mark.parametrize("n", [1, 3, 5])
def test_master_acts_exactly_every_n_steps_from_each_episode_start(n):
    ex, t_ep = _collect(n)
    torch.testing.assert_close(ex["master_acted"], t_ep % n == 0, rtol=0, atol=0)
    sub = ex["sub"]
    held = ~ex["master_acted"][1:]
    assert torch.equal(sub[1:][held], sub[:-1][held]), "the sub-policy changed between master decisions"


def test_master_reward_is_the_macro_sum():
    ex, t_ep = _collect(3)
    acted, valid = ex["master_acted"], ex["master_mask"]
    assert not (valid & ~acted).any()
    # 5-step episodes, period 3: macro steps of 3 then 2 env steps, reward 1 each (raw rewards here).
    want = torch.where(t_ep == 0, 3.0, 2.0)
    torch.testing.assert_close(ex["macro_reward"][valid], want[valid])
    # Only each env's last macro step, cut off by the rollout's end, lacks a complete reward.
    assert int((acted & ~valid).sum()) <= 2


def test_macro_gae_by_hand():
    g, lam, n = 0.9, 0.8, 3
    r = np.array([1, 2, 3, 4, 5, 6, 7], np.float32)[:, None]
    decision = np.array([1, 0, 0, 1, 0, 1, 0], bool)[:, None]
    v = np.array([10, 0, 0, 20, 30, 40, 0], np.float32)[:, None]
    end = np.array([0, 0, 0, 0, 1, 0, 0], bool)[:, None]
    for terminated in (True, False):
        term = end & terminated
        out = macro_gae(r, decision, term, end, v, macro_gamma=g, gae_lambda=lam, macro_duration=n)
        # macro step 1: steps 3-4 (episode ends at 4), reward 9, 2 env steps
        d1 = 9 - 20 if terminated else 9 + g ** (2 / 3) * 30 - 20  # truncated: V_M of the last seen state
        d0 = 6 + g * 20 - 10  # macro step 0: steps 0-2, bootstrap V_M at the next decision
        a0 = d0 + g * lam * d1
        np.testing.assert_allclose(out["advantages"][[0, 3, 5], 0], [a0, d1, 0.0], rtol=1e-6)
        np.testing.assert_allclose(out["returns"][[0, 3], 0], [a0 + 10, d1 + 20], rtol=1e-6)
        np.testing.assert_array_equal(out["valid"][:, 0], [1, 0, 0, 1, 0, 0, 0])  # step 5's macro step is cut off
        np.testing.assert_array_equal(out["macro_reward"][[0, 3], 0], [6, 9])
        np.testing.assert_array_equal(out["length"][[0, 3], 0], [3, 2])


def test_bootstrap_value_before_a_master_choice_is_the_expectation():
    torch.manual_seed(0)
    space = gym.spaces.Dict({"state": gym.spaces.Box(-1, 1, (3,)), "goal": gym.spaces.Box(-1, 1, (2,))})
    p = MLSHPolicy(space, gym.spaces.Box(-1, 1, (2,)), n_subpolicies=3, macro_duration=4)
    obs = {"state": torch.randn(2, 3), "goal": torch.randn(2, 2)}
    state = {"sub": torch.tensor([1, 2]), "counter": torch.tensor([4, 6])}  # env 0 chooses next, env 1 runs sub 2
    with torch.no_grad():
        got = p.value(obs, state)
        x = torch.cat([obs["goal"], obs["state"]], -1)
        pi = torch.softmax(p.master(x), -1)
        v0 = sum(pi[0, k] * p._critic(x[:1], torch.tensor([k]), torch.tensor([0]))[0] for k in range(3))
        v1 = p._critic(x[1:], torch.tensor([2]), torch.tensor([6]))[0]
    torch.testing.assert_close(got, torch.stack([v0, v1]))


@pytest.mark.parametrize("decisions", [0, 1, 5])
def test_master_loss_on_its_decision_rows_equals_the_masked_loss_over_every_row(decisions: int):
    """``evaluate`` computes the master's terms at its complete decisions only; the auxiliary loss and every
    gradient equal the masked loss computed over all rows of the minibatch (0 when it holds no decision)."""
    from hatrl.algos.option_losses import categorical_entropy, masked_mean, masked_ppo_surrogate, masked_value_loss

    obs_space = gym.spaces.Dict({"state": gym.spaces.Box(-np.inf, np.inf, (3,)),
                                 "goal": gym.spaces.Box(-np.inf, np.inf, (2,))})
    torch.manual_seed(0)
    pol = MLSHPolicy(obs_space, gym.spaces.Box(-1.0, 1.0, (2,), np.float32))
    B = 12
    obs = {"state": torch.randn(B, 3), "goal": torch.randn(B, 2)}
    mask = torch.zeros(B, dtype=torch.bool)
    mask[torch.randperm(B)[:decisions]] = True
    extras = {"sub": torch.randint(0, pol.k, (B,)), "state/counter": torch.randint(0, 30, (B,)),
              "master_log_prob": torch.randn(B) - 1.4, "master_advantage": torch.randn(B),
              "master_return": torch.randn(B), "master_mask": mask}
    loss, _ = pol.auxiliary_loss(obs, pol.evaluate(obs, torch.randn(B, 2), extras))
    pol.zero_grad()
    loss.backward()
    grads = {n: p.grad.clone() for n, p in pol.named_parameters() if p.grad is not None}

    x = torch.cat([obs[k] for k in pol.obs_keys], -1)
    logits = pol.master(x)
    lp = torch.log_softmax(logits, -1).gather(1, extras["sub"][:, None]).squeeze(1)
    pg, _ = masked_ppo_surrogate(lp, extras["master_log_prob"], extras["master_advantage"], mask,
                                 clip_coef=pol.master_clip)
    vf = masked_value_loss(pol.master_critic(x).squeeze(-1), extras["master_return"], mask)
    ref = pg + pol.master_vf_coef * vf - pol.master_entropy * masked_mean(categorical_entropy(logits), mask)
    pol.zero_grad()
    ref.backward()
    torch.testing.assert_close(loss, ref)
    for n, p in pol.named_parameters():
        torch.testing.assert_close(grads.get(n, torch.zeros_like(p)),
                                   torch.zeros_like(p) if p.grad is None else p.grad, msg=n)
    if decisions == 0:
        assert loss.item() == 0.0


def test_schedule_blocks():
    s = MLSHSchedule(warmup=2, joint=3)
    assert [s.phase(u) for u in range(6)] == ["warmup", "warmup", "joint", "joint", "joint", "warmup"]
    assert s.trainable(0, GROUPS) == {"master", "critic"}
    assert s.trainable(2, GROUPS) == set(GROUPS)
    assert s.trainable(4, GROUPS) == set(GROUPS)
    assert [u for u in range(12) if s.reset_groups(u)] == [5, 10]
    with pytest.raises(ValueError, match="joint_updates"):
        MLSHSchedule(warmup=2, joint=0)


def _snapshot(engine):
    groups = engine.policy.parameter_groups()
    return {g: [q.detach().clone() for q in ps] for g, ps in groups.items()}


def _moved(engine, before, group):
    return any(not torch.equal(q, b) for q, b in zip(engine.policy.parameter_groups()[group], before[group],
                                                   strict=True))


def _adam_state(engine, group):
    return [q for q in engine.policy.parameter_groups()[group] if q in engine.optimizer.state]


def test_engine_warmup_joint_and_master_reset():
    """warmup 1, joint 2: update 0 trains the master (sub-policies bit-identical, no Adam state), updates 1-2 all;
    update 3 starts a new task sample: the master is reset before its rollout (fresh Adam state), then trains."""
    cfg = tiny_config("hatrl_test/DictCounter-v0", method="mlsh", n_envs=2,
                      method_kwargs={"warmup_updates": 1, "joint_updates": 2})
    engine, envs = build(cfg)
    engine.reset(0)
    before = _snapshot(engine)
    row = engine.iterate()
    assert row["train/phase"] == "warmup"
    assert not _moved(engine, before, "subpolicies") and not _adam_state(engine, "subpolicies")
    assert _moved(engine, before, "master") and _moved(engine, before, "critic")
    for _ in range(2):
        before = _snapshot(engine)
        row = engine.iterate()
        assert row["train/phase"] == "joint"
        assert all(_moved(engine, before, g) for g in GROUPS)
    reset_calls = []
    orig_reset = engine.policy.reset_group
    engine.policy.reset_group = lambda name: (reset_calls.append((name, engine.update_idx)), orig_reset(name))[1]
    before = _snapshot(engine)
    row = engine.iterate()  # a new task sample: a fresh master, reset before the rollout, in warmup
    envs.close()
    assert reset_calls == [("master", 3)]
    assert row["train/phase"] == "warmup"
    assert not _moved(engine, before, "subpolicies")
    steps_per_update = cfg.ppo.n_epochs * (cfg.batch_size // cfg.ppo.minibatch_size)
    master_steps = {int(engine.optimizer.state[q]["step"]) for q in _adam_state(engine, "master")}
    assert master_steps == {steps_per_update}, "the reset master's Adam state was not restarted"
    for key in ["train/policy_loss", "mlsh/master_policy_loss", "mlsh/master_value_loss", "mlsh/master_entropy"]:
        assert math.isfinite(row[key]), key


def test_transfer_freezes_subpolicies_bit_identically_and_trains_a_fresh_master(tmp_path):
    src = train(tiny_config("hatrl_test/DictCounter-v0", method="mlsh", n_envs=2,
                            method_kwargs={"warmup_updates": 1, "joint_updates": 2}), tmp_path / "src",
                progress=False)
    source = load_checkpoint(src)["engine"]["policy"]
    cfg = tiny_config("hatrl_test/DictCounter-v0", method="mlsh", n_envs=2, init_from=str(src), seed=5)
    engine, envs = build(cfg)
    init_transfer(cfg, engine)
    engine.reset(cfg.seed)
    mine = engine.policy.state_dict()
    for k in source:
        same = torch.equal(mine[k], source[k])
        assert same == (not k.startswith(("master.", "master_critic."))), k  # only the master is new
    before = _snapshot(engine)
    for _ in range(3):
        row = engine.iterate()
    envs.close()
    after = engine.policy.state_dict()
    for k in source:
        if not k.startswith(("master.", "master_critic.")):
            assert torch.equal(after[k], source[k]), f"frozen {k} moved"
    assert not _adam_state(engine, "subpolicies") and not _adam_state(engine, "critic")
    assert _moved(engine, before, "master")
    assert row["train/phase"] == "master"


def test_cli_train_and_transfer_end_to_end(tmp_path, capsys):
    src, dst = tmp_path / "src", tmp_path / "dst"
    code = main(["train", "--task", "InvertedPendulum-v5", "--method", "mlsh", "--steps", "192", "--out", str(src),
                 "--policy-kwargs", '{"n_subpolicies": 3, "macro_duration": 4}', *TINY])
    assert code == 0, capsys.readouterr().err
    for f in ["config.json", "progress.csv", "checkpoint.pt"]:
        assert (src / f).exists(), f
    lines = (src / "progress.csv").read_text().splitlines()
    header = lines[0].split(",")
    assert len(lines) == 1 + 3
    assert {"mlsh/choice_frac_0", "mlsh/choice_frac_2", "mlsh/switch_rate", "mlsh/master_policy_loss",
            "policy_loss"} <= set(header)
    for line in lines[1:]:
        row = dict(zip(header, line.split(","), strict=True))
        for k in ["policy_loss", "value_loss", "mlsh/master_policy_loss", "mlsh/master_value_loss"]:
            assert math.isfinite(float(row[k])), k
    code = main(["transfer", "--task", "InvertedPendulum-v5", "--method", "mlsh", "--from", str(src), "--steps",
                 "128", "--out", str(dst), *TINY])
    assert code == 0, capsys.readouterr().err
    a, b = load_checkpoint(src)["engine"]["policy"], load_checkpoint(dst)["engine"]["policy"]
    assert b["sub_log_std"].shape[0] == 3  # the structure came from the source run
    assert all(torch.equal(a[k], b[k]) for k in a if k.startswith(("sub_means.", "sub_log_std", "critic.")))
    code = main(["transfer", "--task", "InvertedPendulum-v5", "--method", "mlsh", "--from", str(src), "--steps",
                 "128", "--out", str(tmp_path / "bad"), "--method-kwargs", '{"warmup_updates": 3}', *TINY])
    assert code == 2 and "accepts" in capsys.readouterr().err


def test_resume_across_a_master_reset_equals_uninterrupted(tmp_path, monkeypatch):
    """Stop after 3 of 6 updates (checkpoints every 2; update 3 resets the master), resume: identical."""

    cfg = tiny_config("hatrl_test/DictCounter-v0", method="mlsh", n_envs=2, total_steps=64 * 2 * 6,
                      checkpoint_every=2, method_kwargs={"warmup_updates": 1, "joint_updates": 2})
    full = train(cfg, tmp_path / "full", progress=False)
    train_interrupted(cfg, tmp_path / "cut", monkeypatch, after=3)
    train(cfg, tmp_path / "cut", resume=True, progress=False)
    a, b = load_checkpoint(full)["engine"], load_checkpoint(tmp_path / "cut")["engine"]
    assert all(torch.equal(a["policy"][k], b["policy"][k]) for k in a["policy"])
    assert all(torch.equal(a["state"][k], b["state"][k]) for k in a["state"])


def _macro_roll(seed: int = 0):
    """A hand-made rollout ``[T, N]`` of the extras :meth:`MLSHPolicy.postprocess_rollout` reads (period 3)."""
    rng = np.random.default_rng(seed)
    T, N = 12, 2
    acted = np.zeros((T, N), bool)
    acted[::3] = True
    end = np.zeros((T, N), bool)
    end[7, 0] = True
    acted[8, 0] = True  # a new episode starts with a decision
    ex = {"master_acted": torch.from_numpy(acted),
          "master_value": torch.from_numpy(rng.normal(size=(T, N)).astype(np.float32))}
    return {"rewards": rng.normal(size=(T, N)).astype(np.float32), "terminated": end.copy(), "episode_end": end,
            "extras": ex}


@pytest.mark.parametrize("macro_lambda", [None, 0.95, 0.0])
def test_macro_lambda_sets_the_masters_gae_lambda_and_none_keeps_the_engines(macro_lambda):
    """``macro_lambda`` is the master's own GAE lambda; None (the default, every run before the option) reuses
    the engine's ``gae_lambda``: the advantages equal :func:`macro_gae`'s at that lambda, and differ from the
    other's."""
    space = gym.spaces.Dict({"state": gym.spaces.Box(-1, 1, (3,)), "goal": gym.spaces.Box(-1, 1, (2,))})
    p = MLSHPolicy(space, gym.spaces.Box(-1, 1, (2,)), macro_duration=3, macro_lambda=macro_lambda)
    roll = _macro_roll()
    p.postprocess_rollout(roll, gamma=0.98, gae_lambda=0.8)
    lam = 0.8 if macro_lambda is None else macro_lambda
    ex = roll["extras"]
    for want_lam, equal in ((lam, True), (0.5, False)):
        want = macro_gae(roll["rewards"], ex["master_acted"].numpy(), roll["terminated"], roll["episode_end"],
                         ex["master_value"].numpy(), macro_gamma=0.98 ** 3, gae_lambda=want_lam, macro_duration=3)
        assert np.allclose(ex["master_return"].numpy(), want["returns"], rtol=1e-6) == equal


def test_master_init_gain_scales_the_masters_last_layer_at_start_and_at_every_reset():
    """The master's output layer is orthogonal with gain ``master_init_gain`` (its singular values), at the
    start and after the pretraining's resets; a non-positive gain or a macro lambda outside [0, 1] is refused."""
    space = gym.spaces.Dict({"state": gym.spaces.Box(-1, 1, (3,)), "goal": gym.spaces.Box(-1, 1, (2,))})
    act = gym.spaces.Box(-1, 1, (2,))
    for gain in (0.01, 1.0):
        torch.manual_seed(0)
        p = MLSHPolicy(space, act, n_subpolicies=4, hidden=(16,), master_init_gain=gain)
        for _ in range(2):
            last = p.master.layers[-1].weight.detach()
            torch.testing.assert_close(torch.linalg.svdvals(last), torch.full((4,), gain), rtol=1e-5, atol=1e-7)
            with torch.no_grad():
                p.master.layers[-1].weight.mul_(3.0)  # trained away from its start
            p.reset_group("master")
    with pytest.raises(ValueError, match="master_init_gain"):
        MLSHPolicy(space, act, master_init_gain=0.0)
    with pytest.raises(ValueError, match="macro_lambda"):
        MLSHPolicy(space, act, macro_lambda=1.5)
