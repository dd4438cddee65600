"""Option-critic (PPOC): call-and-return option execution, bootstrap values, losses, diagnostics, and the method
end to end through the engine and the CLI (pretraining, then a transfer that finetunes every group)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from hatrl.algos.option_losses import masked_ppo_surrogate, termination_loss
from hatrl.cli import main
from hatrl.policies.networks import BatchedMLP
from hatrl.policies.option_critic import OptionCriticPolicy, sample_categorical
from hatrl.runs import load_checkpoint
from hatrl.train import build
from tests.conftest import tiny_config, train_interrupted

OBS = gym.spaces.Dict({"state": gym.spaces.Box(-np.inf, np.inf, (3,)), "goal": gym.spaces.Box(-np.inf, np.inf, (2,))})
ACT = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)


pytestmark = pytest.mark.usefixtures("one_torch_thread")
TINY = ["--n-steps", "64", "--n-epochs", "2", "--minibatch-size", "32", "--checkpoint-every", "1", "--quiet",
        "--tensorboard", "false"]


def _policy(**kw) -> OptionCriticPolicy:
    torch.manual_seed(0)
    return OptionCriticPolicy(OBS, ACT, **kw)


def _obs(b: int) -> dict[str, torch.Tensor]:
    return {"state": torch.randn(b, 3), "goal": torch.randn(b, 2)}


def _set_termination_bias(p: OptionCriticPolicy, biases: list[float]) -> None:
    """Make beta(s, o) = sigmoid(bias_o) for every state (zero output weights)."""
    with torch.no_grad():
        p.terminations.weights[-1].zero_()
        p.terminations.biases[-1].copy_(torch.tensor(biases).view(-1, 1, 1))


def _set_policy_over_options(p: OptionCriticPolicy, logits: list[float]) -> None:
    with torch.no_grad():
        last = p.policy_over_options.layers[-1]
        last.weight.zero_()
        last.bias.copy_(torch.tensor(logits))


def _run(p: OptionCriticPolicy, steps: int, b: int, state=None):
    state = state or p.initial_state(b)
    rows = []
    with torch.no_grad():
        for _ in range(steps):
            prev = state["option"].clone()
            step = p.act(_obs(b), state)
            rows.append((prev, step))
            state = step.state
    return rows


def test_options_switch_only_on_termination_samples_and_persist_until_then():
    p = _policy()
    _set_termination_bias(p, [0.0, -1.0, 1.0, 2.0])  # beta = 0.5, 0.27, 0.73, 0.88
    torch.manual_seed(1)
    rows = _run(p, 150, 24)
    term_count = np.zeros(4)
    at_risk = np.zeros(4)
    for t, (prev, step) in enumerate(rows):
        ex = step.extras
        init = prev < 0
        assert bool(init.all()) == (t == 0)
        assert torch.equal(ex["option_start"], init | ex["terminate"])
        assert not (ex["terminate"] & init).any(), "no termination sample where no option ran"
        keep = ~ex["option_start"]
        assert torch.equal(ex["option"][keep], prev[keep]), "an option changed without terminating"
        assert torch.equal(step.state["option"], ex["option"])
        for o in range(4):
            sel = prev == o
            at_risk[o] += int(sel.sum())
            term_count[o] += int((ex["terminate"] & sel).sum())
    rate = term_count / at_risk
    beta = 1 / (1 + np.exp(-np.array([0.0, -1.0, 1.0, 2.0])))
    # Termination samples are Bernoulli(beta(s, o_prev)): within 4 binomial standard errors.
    assert np.all(np.abs(rate - beta) < 4 * np.sqrt(beta * (1 - beta) / at_risk)), (rate, beta)


def test_option_runs_until_it_terminates_then_the_policy_over_options_chooses():
    """Option 0 always terminates, option 2 never does, pi_Omega strongly prefers option 2: an episode that
    starts in option 0 switches to 2 at the first step and stays there."""
    p = _policy()
    _set_termination_bias(p, [40.0, 40.0, -40.0, 40.0])
    _set_policy_over_options(p, [0.0, 0.0, 40.0, 0.0])
    state = {"option": torch.zeros(4, dtype=torch.long)}
    rows = _run(p, 50, 4, state)
    assert rows[0][1].extras["terminate"].all() and (rows[0][1].extras["option"] == 2).all()
    for _, step in rows[1:]:
        assert not step.extras["terminate"].any() and (step.extras["option"] == 2).all()


def test_episode_start_clears_the_option_and_forces_a_choice():
    p = _policy()
    state = p.initial_state(3)
    step = p.act(_obs(3), state)
    assert step.extras["option_start"].all() and not step.extras["terminate"].any()
    state = p.reset_state(step.state, torch.tensor([True, False, True]))
    assert state["option"].tolist()[0] == -1 and state["option"].tolist()[2] == -1
    assert state["option"][1] == step.state["option"][1]


def test_value_is_the_option_value_on_arrival():
    p = _policy()
    x = _obs(5)
    with torch.no_grad():
        xf = torch.cat([x["goal"], x["state"]], -1)  # Dict keys in sorted order
        q = p.critic(xf)
        pi = torch.softmax(p.policy_over_options(xf), -1)
        beta = p.betas(xf)
        v = (pi * q).sum(-1)
        o = torch.tensor([0, 1, 2, 3, -1])
        got = p.value(x, {"option": o})
        oc = o.clamp(min=0)
        want = (1 - beta[range(5), oc]) * q[range(5), oc] + beta[range(5), oc] * v
        want[4] = v[4]
    torch.testing.assert_close(got, want)


def test_deterministic_act_is_greedy_and_reproducible():
    p = _policy()
    x = _obs(6)
    state = {"option": torch.tensor([0, 1, 2, 3, -1, 0])}
    a = p.act(x, state, deterministic=True)
    b = p.act(x, state, deterministic=True)
    assert torch.equal(a.actions, b.actions) and torch.equal(a.extras["option"], b.extras["option"])


@pytest.mark.parametrize("fused", [False, True])
def test_batched_mlp_matches_separate_mlps(fused: bool):
    net = BatchedMLP(3, 5, (7, 4), 2, "tanh", out_gain=0.5, fused_first_layer=fused)
    assert net.weights[0].shape == ((5, 3, 7) if fused else (3, 5, 7))
    with torch.no_grad():
        for b in net.biases:
            b.normal_()
    x = torch.randn(6, 5)
    out = net(x)
    assert out.shape == (3, 6, 2)
    torch.testing.assert_close(net.forward_feature_major(x), out.transpose(1, 2))
    for i in range(3):
        h = torch.tanh(x @ net.layer_weight(0, i) + net.biases[0][i])
        h = torch.tanh(h @ net.layer_weight(1, i) + net.biases[1][i])
        torch.testing.assert_close(out[i], h @ net.layer_weight(2, i) + net.biases[2][i])


@pytest.mark.parametrize("fused", [False, True])
@pytest.mark.parametrize("index", [[2], [1, 1, 1, 1, 1], [0, 3, 1, 3, 0, 2, 3], [3, 0, 0, 3, 3, 0]],
                         ids=["one-row", "one-member", "all-members", "two-members"])
def test_batched_mlp_rows_compute_the_gathered_forward_and_its_gradients(fused: bool, index: list[int]):
    """``forward_rows`` (each row through its own member only) equals the full forward gathered at the rows'
    members, and so do the gradients of every parameter (zero for the members no row uses)."""
    torch.manual_seed(1)
    nets = [BatchedMLP(4, 5, (7, 6), 3, "tanh", out_gain=0.5, fused_first_layer=fused) for _ in range(2)]
    nets[1].load_state_dict(nets[0].state_dict())
    with torch.no_grad():
        for b0, b1 in zip(nets[0].biases, nets[1].biases, strict=True):
            b1.copy_(b0.normal_())
    idx = torch.tensor(index)
    x = torch.randn(len(index), 5)
    w = torch.randn(len(index), 3)
    full = nets[0](x)[idx, torch.arange(len(index))]
    rows = nets[1].forward_rows(x, idx)
    torch.testing.assert_close(rows, full, rtol=1e-6, atol=1e-6)
    (full * w).sum().backward()
    (rows * w).sum().backward()
    for p0, p1 in zip(nets[0].parameters(), nets[1].parameters(), strict=True):
        g1 = torch.zeros_like(p1) if p1.grad is None else p1.grad
        torch.testing.assert_close(g1, p0.grad, rtol=1e-5, atol=1e-6)


def test_batched_mlp_layouts_draw_the_same_initial_members():
    """Both first-layer layouts draw every member's weights in the same order: the same seed gives the same
    networks, and a re-initialization with a generator redoes them."""
    nets = []
    for fused in (False, True):
        torch.manual_seed(3)
        nets.append(BatchedMLP(4, 5, (7,), 2, "relu", out_gain=0.5, fused_first_layer=fused))
    for layer in range(2):
        for i in range(4):
            assert torch.equal(nets[0].layer_weight(layer, i), nets[1].layer_weight(layer, i))
    before = [w.clone() for w in nets[1].weights]
    nets[1].reset_parameters(torch.Generator().manual_seed(0))
    assert not torch.equal(before[0], nets[1].weights[0])
    nets[1].reset_parameters(torch.Generator().manual_seed(0))
    again = [w.clone() for w in nets[1].weights]
    nets[1].reset_parameters(torch.Generator().manual_seed(0))
    assert all(torch.equal(a, w) for a, w in zip(again, nets[1].weights, strict=True))


def test_sample_categorical_matches_the_distribution():
    torch.manual_seed(0)
    probs = torch.tensor([0.1, 0.6, 0.0, 0.3])
    draws = sample_categorical(probs.log().expand(40000, 4))
    freq = torch.bincount(draws, minlength=4).float() / 40000
    torch.testing.assert_close(freq, probs, atol=0.01, rtol=0)


def test_termination_loss_lowers_beta_where_the_option_is_better():
    beta = torch.tensor([0.5, 0.5, 0.5], requires_grad=True)
    adv = torch.tensor([1.0, -1.0, 5.0])  # keep, switch, (masked out)
    loss, _ = termination_loss(beta, adv, torch.tensor([True, True, False]))
    loss.backward()
    assert beta.grad[0] > 0 and beta.grad[1] < 0 and beta.grad[2] == 0  # descent: beta_0 down, beta_1 up
    new, old = torch.zeros(4, requires_grad=True), torch.zeros(4)
    loss, m = masked_ppo_surrogate(new, old, torch.ones(4), torch.zeros(4, dtype=torch.bool), clip_coef=0.2)
    assert loss == 0 and m["approx_kl"] == 0  # no choice in the minibatch: finite zero, not NaN


def test_rollout_diagnostics_by_hand():
    p = _policy()
    # One env, 8 steps: options 1 1 1 | 2 2 | 2 (a termination that re-chose 2) | 0 0 ; episode start at t=0.
    option = torch.tensor([1, 1, 1, 2, 2, 2, 0, 0])[:, None]
    start = torch.tensor([1, 0, 0, 1, 0, 1, 1, 0], dtype=torch.bool)[:, None]
    terminate = start.clone()
    terminate[0] = False
    d = p.rollout_diagnostics({"option": option, "option_start": start, "terminate": terminate})
    assert d["oc/termination_rate"] == pytest.approx(3 / 7)
    assert d["oc/option_duration_mean"] == pytest.approx((3 + 2 + 1) / 3)
    assert d["oc/switch_fraction"] == pytest.approx(2 / 3)
    assert d["oc/option_frac_2"] == pytest.approx(3 / 8)


def test_engine_update_trains_every_group_and_logs_finite_losses():
    cfg = tiny_config("hatrl_test/DictCounter-v0", method="option-critic", n_envs=2)
    engine, envs = build(cfg)
    engine.reset(0)
    before = {n: p.detach().clone() for n, p in engine.policy.named_parameters()}
    row = engine.iterate()
    envs.close()
    for key in ["train/policy_loss", "train/value_loss", "oc/termination_loss", "oc/omega_policy_loss",
                "oc/omega_entropy", "oc/termination_rate", "oc/option_duration_mean"]:
        assert math.isfinite(row[key]), key
    groups = engine.policy.parameter_groups()
    for name, params in groups.items():
        ids = {id(q) for q in params}
        assert any(not torch.equal(q, before[n]) for n, q in engine.policy.named_parameters() if id(q) in ids), name


def test_cli_pretrain_then_transfer_finetunes_every_group(tmp_path, capsys):
    src, dst = tmp_path / "src", tmp_path / "dst"
    code = main(["train", "--task", "hatrl_test/DictCounter-v0", "--method", "option-critic", "--steps", "128",
                 "--out", str(src), "--policy-kwargs", '{"n_options": 3}', *TINY])
    assert code == 0, capsys.readouterr().err
    for f in ["config.json", "progress.csv", "checkpoint.pt"]:
        assert (src / f).exists(), f
    header = (src / "progress.csv").read_text().splitlines()[0].split(",")
    assert {"oc/termination_rate", "oc/option_duration_mean", "oc/option_frac_2", "oc/termination_loss"} <= set(header)
    code = main(["transfer", "--task", "hatrl_test/DictCounter-v0", "--method", "option-critic", "--from", str(src),
                 "--steps", "128", "--out", str(dst), *TINY])
    assert code == 0, capsys.readouterr().err
    a = load_checkpoint(src)["engine"]["policy"]
    b = load_checkpoint(dst)["engine"]["policy"]
    assert a.keys() == b.keys() and a["option_log_std"].shape[0] == 3  # n_options came from the source run
    prefixes = ["option_means.", "option_log_std", "terminations.", "policy_over_options.", "critic."]
    for prefix in prefixes:  # finetune: every group moved away from the source
        assert any(not torch.equal(a[k], b[k]) for k in a if k.startswith(prefix)), prefix
    code = main(["transfer", "--task", "hatrl_test/DictCounter-v0", "--method", "option-critic", "--from", str(src),
                 "--steps", "128", "--out", str(tmp_path / "bad"), "--policy-kwargs", '{"n_options": 4}', *TINY])
    assert code == 2 and "shape" in capsys.readouterr().err


def test_resume_equals_uninterrupted(tmp_path, monkeypatch):
    """The running options are part of the checkpoint: a resumed run continues them bit-exactly."""
    from hatrl.train import train

    cfg = tiny_config("hatrl_test/DictCounter-v0", method="option-critic", n_envs=2, total_steps=64 * 2 * 4,
                      checkpoint_every=2)
    full = train(cfg, tmp_path / "full", progress=False)
    train_interrupted(cfg, tmp_path / "cut", monkeypatch, after=3)
    train(cfg, tmp_path / "cut", resume=True, progress=False)
    a, b = load_checkpoint(full)["engine"], load_checkpoint(tmp_path / "cut")["engine"]
    assert all(torch.equal(a["policy"][k], b["policy"][k]) for k in a["policy"])
    assert torch.equal(a["state"]["option"], b["state"]["option"])
