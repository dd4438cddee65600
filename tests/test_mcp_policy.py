"""MCPPolicy: the composite's log-prob against a Normal reference, batched primitives against a loop, the
parameter groups, freezing by group, gating re-initialization and the transfer compatibility check."""

from __future__ import annotations

import dataclasses
import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch.distributions import Normal

from hatrl.distributions import COMPOSITE_MAX_LOG_STD
from hatrl.policies.composite_config import PRESETS, CompositeConfig
from hatrl.policies.gaussian import GaussianPolicy
from hatrl.policies.mcp import MCPPolicy

S, G, A, K, B = 7, 2, 3, 4, 16
# Small networks keep the suite fast; the defaults are built once in test_default_sizes_follow_mcp.
SMALL = dict(n_primitives=K, primitive_trunk=(32, 16), primitive_branch=(16,), gating_state_hidden=(16,),
             gating_goal_hidden=(8,), gating_hidden=(16,), critic_hidden=(16,))


def spaces(state: int = S, goal: int = G, act: int = A) -> tuple[gym.spaces.Dict, gym.spaces.Box]:
    box = lambda n: gym.spaces.Box(-np.inf, np.inf, (n,), np.float32)  # noqa: E731
    return gym.spaces.Dict({"state": box(state), "goal": box(goal)}), gym.spaces.Box(-1, 1, (act,), np.float32)


def make(seed: int = 0, **kw: object) -> MCPPolicy:
    torch.manual_seed(seed)
    return MCPPolicy(*spaces(), CompositeConfig(**{**SMALL, **kw}))


def batch(seed: int = 1, n: int = B) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {"state": torch.randn(n, S, generator=g), "goal": torch.randn(n, G, generator=g)}


def test_default_and_mcp_presets() -> None:
    mp = MCPPolicy(*spaces(), CompositeConfig(preset="mcp"))
    assert [lin.out_features for lin in mp.primitives["trunk"].layers] == [512, 256]
    assert [tuple(w.shape) for w in mp.primitives["branch"].weights] == [(256, 8, 256), (8, 256, 2 * A)]
    assert [lin.out_features for lin in mp.gating["state"].layers] == [512, 256]
    assert [lin.out_features for lin in mp.gating["goal"].layers] == [512, 256]
    assert [lin.in_features for lin in mp.gating["head"].layers] == [512, 256]
    d = MCPPolicy(*spaces())  # the default preset: a 256x256 trunk, linear branches, one gating MLP on (s, g)
    assert [lin.out_features for lin in d.primitives["trunk"].layers] == [256, 256]
    assert [tuple(w.shape) for w in d.primitives["branch"].weights] == [(256, 8, 2 * A)]
    assert not d.gating["state"].layers and not d.gating["goal"].layers
    assert [lin.in_features for lin in d.gating["head"].layers] == [S + G, 256, 256]
    mixed = MCPPolicy(*spaces(), CompositeConfig(preset="mcp", primitive_trunk=(32,)))  # explicit sizes win
    assert mixed.sizes["primitive_trunk"] == (32,) and mixed.sizes["gating_hidden"] == (256,)
    with pytest.raises(ValueError, match="preset"):
        MCPPolicy(*spaces(), CompositeConfig(preset="huge"))
    for p in (mp, d):
        step = p.act(batch(), {})
        assert step.actions.shape == (B, A) and step.extras["weights"].shape == (B, 8)
        # Gating starts near 0.5 everywhere and the log-std at log_std_init.
        assert torch.allclose(step.extras["weights"], torch.full((B, 8), 0.5), atol=0.05)
        mu, log_std = p.primitive_params(batch()["state"])
        assert torch.allclose(log_std, torch.zeros_like(log_std), atol=0.05)


def test_the_config_is_the_policy_kwargs() -> None:
    """A run's ``policy_kwargs`` are the config's fields: JSON lists become tuples, an unknown key is a TypeError
    (the method's factory turns it into a ConfigError naming --policy-kwargs), a bad value a ValueError."""
    from hatrl.errors import ConfigError
    from hatrl.methods import get_method

    assert CompositeConfig(primitive_trunk=[32], critic_hidden=[8]) == CompositeConfig(primitive_trunk=(32,),
                                                                                       critic_hidden=(8,))
    assert CompositeConfig(preset="mcp").sizes == PRESETS["mcp"]
    assert CompositeConfig(preset="mcp", gating_hidden=[7]).sizes == {**PRESETS["mcp"], "gating_hidden": (7,)}
    assert MCPPolicy(*spaces(), CompositeConfig(n_primitives=3)).config.n_primitives == 3
    with pytest.raises(TypeError, match="bogus"):
        CompositeConfig(bogus=1)
    for bad in ({"activation": "sigmoid"}, {"gating_goal_hidden": [0]}, {"gating_init_weight": 1.0},
                {"state_dependent_std": "yes"}, {"alpha": -1.0}):
        with pytest.raises(ValueError):
            CompositeConfig(**bad)
    make_policy = get_method("mcp").make_policy
    with pytest.raises(ConfigError, match="--policy-kwargs"):
        make_policy(*spaces(), {"bogus": 1}, {})
    with pytest.raises(ConfigError, match="activation"):
        make_policy(*spaces(), {"activation": "sigmoid"}, {})


@pytest.mark.parametrize("name,value", [("gating_std_grad", True), ("log_std_mean_grad", False),
                                        ("gating_temperature", 1.0)])
def test_a_removed_option_is_rejected_with_where_its_measurements_are(name: str, value: object) -> None:
    """A saved run config's or ``--policy-kwargs``' removed option, even at its old default, gets one error that
    says it was removed and points to its decision page (not a bare unknown key); CompositeConfig has no such
    field."""
    from hatrl.errors import ConfigError
    from hatrl.methods import get_method
    from hatrl.policies.composite_config import REMOVED_OPTIONS, check_removed_options

    assert name in REMOVED_OPTIONS
    assert name not in {f.name for f in dataclasses.fields(CompositeConfig)}
    with pytest.raises(TypeError, match=name):
        CompositeConfig(n_primitives=3, **{name: value})
    with pytest.raises(TypeError, match=rf"^{name}: removed .*docs/decisions/composite-options\.md"):
        check_removed_options({"n_primitives": 3, name: value})
    check_removed_options(dict(SMALL))  # the others pass
    for method in ("mcp", "hat"):
        with pytest.raises(ConfigError, match=rf"bad --policy-kwargs .*{name}: removed .*composite-options\.md"):
            get_method(method).make_policy(*spaces(), {**SMALL, name: value}, {})


@pytest.mark.parametrize("value", [True, False])
def test_dr_std_grad_was_removed_and_naming_it_is_one_error_that_says_how_to_fix_it(tmp_path, capsys, value):
    """DR's gradient always reaches the primitives' means and stds now (what ``dr_std_grad=true`` did; ``false``
    measured no better): HAT's ``--method-kwargs`` or ``--policy-kwargs`` naming it, at either value, get one error
    that says so, where the measurements are and how to fix the config; nothing is written."""
    from hatrl.cli import main
    from hatrl.errors import ConfigError
    from hatrl.methods import get_method

    fix = r"hat-regularizers\.md\)\. Delete it from the config; .*tools/restamp_removed_options\.py RUN_DIR"
    with pytest.raises(ConfigError, match=rf"^--method-kwargs of the HAT method: dr_std_grad: removed \(hatrl always "
                                          rf"computes DR's gradient on the primitives' means and stds .*, what "
                                          rf"dr_std_grad=true did; .*{fix}"):
        get_method("hat").resolve_kwargs({"alpha": 0.1, "dr_std_grad": value})
    with pytest.raises(ConfigError, match=rf"bad --policy-kwargs .*dr_std_grad: removed .*{fix}"):
        get_method("hat").make_policy(*spaces(), {**SMALL, "dr_std_grad": value}, {})
    out = tmp_path / "r"
    assert main(["train", "--task", "hatrl_test/DictCounter-v0", "--method", "hat", "--steps", "64", "--n-steps",
                 "64", "--out", str(out), "--method-kwargs", f'{{"dr_std_grad": {str(value).lower()}}}']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "dr_std_grad: removed" in err[0] and "restamp_removed_options.py" in err[0], err
    assert not out.exists()
    with pytest.raises(ConfigError, match="unknown"):  # MCP's pretraining never took it
        get_method("mcp").resolve_kwargs({"dr_std_grad": True})


@pytest.mark.parametrize("state_dependent_std", [True, False])
def test_log_prob_and_entropy_match_a_normal_reference(state_dependent_std: bool) -> None:
    p = make(state_dependent_std=state_dependent_std, log_std_init=-0.7)
    obs = batch()
    step = p.act(obs, {})
    ev = p.evaluate(obs, step.actions, step.extras)
    torch.testing.assert_close(ev.log_prob, step.log_prob)
    # Reference composite in float64, straight from the rule precision = sum w/sigma^2.
    w = ev.extras["weights"].double().unsqueeze(-1)
    mu, ls = ev.extras["prim_mean"].double(), ev.extras["prim_log_std"].double()
    prec = (w / torch.exp(2 * ls)).sum(1)
    mean = (w * mu / torch.exp(2 * ls)).sum(1) / prec
    ref = Normal(mean, prec.rsqrt())
    torch.testing.assert_close(ev.log_prob.double(), ref.log_prob(step.actions.double()).sum(-1), rtol=1e-4,
                               atol=1e-4)
    torch.testing.assert_close(ev.entropy.double(), ref.entropy().sum(-1), rtol=1e-4, atol=1e-4)
    det = p.act(obs, {}, deterministic=True)
    torch.testing.assert_close(det.actions.double(), mean, rtol=1e-5, atol=1e-5)
    # act's log-prob comes from its noise (and, deterministic, is the density at the mean): the same values.
    torch.testing.assert_close(det.log_prob.double(), ref.log_prob(mean).sum(-1), rtol=1e-4, atol=1e-4)


def test_same_seed_same_actions() -> None:
    a1 = (lambda p: (torch.manual_seed(5), p.act(batch(), {}).actions)[1])(make(3))
    a2 = (lambda p: (torch.manual_seed(5), p.act(batch(), {}).actions)[1])(make(3))
    assert torch.equal(a1, a2)


def test_batched_primitives_equal_a_loop_over_primitives() -> None:
    p = make(primitive_branch=(16, 12))  # two branch layers: the GEMM first layer and a bmm layer
    s = batch()["state"]
    h = p.primitives["trunk"](s)
    out = p.primitives["branch"](h)  # [k, B, 2A]
    br = p.primitives["branch"]
    for i in range(K):
        x = h
        for layer, b in enumerate(br.biases):
            x = x @ br.layer_weight(layer, i) + b[i, 0]
            if layer < len(br.weights) - 1:
                x = torch.relu(x)
        torch.testing.assert_close(out[i], x)


def test_log_std_stays_in_bounds_and_weights_underflow_safely() -> None:
    p = make(log_std_min=-3.0, log_std_max=0.5)
    s = batch()["state"]
    for push in (-1e4, 1e4):  # saturate the log-std head both ways
        with torch.no_grad():
            p.primitives["branch"].biases[-1][..., A:] = push
        _, log_std = p.primitive_params(s)
        assert torch.all(log_std >= -3.0) and torch.all(log_std <= 0.5)
    with torch.no_grad():  # every gate shut: sigmoid underflows to exactly 0 in float32
        p.gating["head"].layers[-1].bias.fill_(-500.0)
    obs = batch()
    step = p.act(obs, {})
    ev = p.evaluate(obs, step.actions, step.extras)
    assert torch.all(step.extras["weights"] == 0)
    for t in (step.actions, ev.log_prob, ev.entropy):
        assert torch.isfinite(t).all()
    ev.log_prob.mean().backward()
    assert all(torch.isfinite(q.grad).all() for q in p.parameters() if q.grad is not None)
    assert ev.entropy.max().item() <= A * (COMPOSITE_MAX_LOG_STD + 0.5 * (1 + np.log(2 * np.pi))) + 1e-4


def test_state_independent_stds_are_parameters_of_the_primitives() -> None:
    """``state_dependent_std=False``: one log-std per primitive and dimension, the same at every state, starting
    at ``log_std_init``, inside the bounds, trained (and frozen, and transferred) with the primitives."""
    p = make(state_dependent_std=False, log_std_init=-1.5, log_std_min=-3.0, log_std_max=0.5)
    mu, log_std = p.primitive_params(batch()["state"])
    assert log_std.shape == mu.shape == (B, K, A)
    torch.testing.assert_close(log_std, torch.full_like(log_std, -1.5))
    assert p.primitives["branch"].biases[-1].shape[-1] == A  # the branch outputs the means only
    assert any(q is p.primitives["log_std"].pre for q in p.parameter_groups()["primitives"])
    obs = batch()
    step = p.act(obs, {})
    p.evaluate(obs, step.actions, step.extras).log_prob.sum().backward()
    assert torch.count_nonzero(p.primitives["log_std"].pre.grad) == K * A
    for push in (-1e4, 1e4):
        with torch.no_grad():
            p.primitives["log_std"].pre.fill_(push)
        assert torch.all(p.primitive_params(obs["state"])[1].abs() <= 3.0)
    other = make(1, state_dependent_std=False, log_std_init=-1.5, log_std_min=-3.0, log_std_max=0.5)
    other.load_primitives(p.state_dict())
    assert torch.equal(other.primitives["log_std"].pre, p.primitives["log_std"].pre)
    with pytest.raises(ValueError, match="state_dependent_std"):
        make(log_std_min=-3.0, log_std_max=0.5).load_primitives(p.state_dict())
    with pytest.raises(ValueError, match="state_dependent_std"):
        make(state_dependent_std="no")  # type: ignore[arg-type]


def test_gates_start_at_gating_init_weight_and_a_reset_restores_it() -> None:
    p = make(gating_init_weight=0.9)
    obs = batch()
    w = p.act(obs, {}).extras["weights"]
    assert torch.allclose(w, torch.full_like(w, 0.9), atol=0.02)
    with torch.no_grad():
        p.gating["head"].layers[-1].bias.fill_(5.0)
    p.reset_gating(generator_seed=0)
    torch.testing.assert_close(p.act(obs, {}).extras["weights"], w, atol=0.02, rtol=0)
    assert torch.count_nonzero(make().gating["head"].layers[-1].bias) == 0  # the default: sigmoid(0)
    for bad in (0.0, 1.0, "0.5"):
        with pytest.raises(ValueError, match="gating_init_weight"):
            make(gating_init_weight=bad)


def test_gating_init_weights_start_each_gate_at_its_own_weight_and_a_reset_restores_them() -> None:
    given = (0.05, 0.1, 0.2, 0.4)
    p = make(gating_init_weights=list(given), gating_normalized=True)  # JSON gives a list
    assert p.config.gating_init_weights == given
    obs = batch()
    w = p.act(obs, {}).extras["weights"]
    torch.testing.assert_close(w, torch.tensor(given).expand_as(w), atol=0.01, rtol=0)
    # The normalized composite reads the blend in the given proportions, at the sum k * gating_init_weight.
    log_w = p.composite_log_weights(torch.log(torch.tensor([given])))
    torch.testing.assert_close(log_w.exp(), torch.tensor([given]) / sum(given) * (K * 0.5))
    with torch.no_grad():
        p.gating["head"].layers[-1].bias.fill_(5.0)
    p.reset_gating(generator_seed=0)  # a transfer's re-initialization starts it there again
    torch.testing.assert_close(p.act(obs, {}).extras["weights"], w, atol=0.01, rtol=0)
    for bad in ([0.5] * (K - 1), [0.5, 0.5, 0.5, 1.0], [0.5, 0.5, 0.5, True], "0.5", 0.5):
        with pytest.raises(ValueError, match="gating_init_weights"):
            make(gating_init_weights=bad)


def test_gating_init_gain_starts_the_gates_varying_with_the_goal_and_a_reset_keeps_it() -> None:
    obs = batch(n=256)
    moved = {**obs, "goal": obs["goal"].flip(0)}  # the same states, other goals

    @torch.no_grad()
    def goal_effect(p: MCPPolicy) -> float:  # how much the gates change when only the goal changes
        return float((p.act(obs, {}).extras["weights"] - p.act(moved, {}).extras["weights"]).abs().mean())

    symmetric, varied = make(), make(gating_init_gain=1.0)
    assert goal_effect(symmetric) < 2e-3  # the default: every gate at 0.5 whatever the goal
    assert goal_effect(varied) > 0.02  # 10x the default's at least
    before = goal_effect(varied)
    varied.reset_gating(generator_seed=3)  # transfer's re-initialization keeps the policy's gain
    assert goal_effect(varied) > 0.02 and goal_effect(varied) != before
    w = varied.act(obs, {}).extras["weights"].detach()
    assert abs(float(w.mean()) - 0.5) < 0.1  # still around gating_init_weight on average
    for bad in (-0.1, 11.0, "1"):
        with pytest.raises(ValueError, match="gating_init_gain"):
            make(gating_init_gain=bad)


def test_parameter_groups_are_disjoint_and_cover_everything() -> None:
    p = make()
    groups = p.parameter_groups()
    assert list(groups) == ["primitives", "gating", "critic"]
    ids = [id(q) for g in groups.values() for q in g]
    assert len(ids) == len(set(ids)) == len(list(p.parameters()))


def rl_loss(p: MCPPolicy, obs: dict[str, torch.Tensor]) -> torch.Tensor:
    step = p.act(obs, {})
    ev = p.evaluate(obs, step.actions.detach(), step.extras)
    adv = torch.linspace(-1, 1, B)
    return -(ev.log_prob * adv).mean() + (ev.value - adv).pow(2).mean()


@pytest.mark.parametrize("frozen, trained", [("primitives", "gating"), ("gating", "primitives")])
def test_requires_grad_masks_by_group(frozen: str, trained: str) -> None:
    p = make()
    for q in p.parameter_groups()[frozen]:
        q.requires_grad_(False)
    rl_loss(p, batch()).backward()
    assert all(q.grad is None for q in p.parameter_groups()[frozen])
    assert all(q.grad is not None for q in p.parameter_groups()[trained])
    assert sum(q.grad.abs().sum() for q in p.parameter_groups()[trained]) > 0


def test_frozen_group_is_bit_identical_under_adam_with_momentum() -> None:
    """Adam skips parameters whose grad is None, momentum and weight decay included (AdamW as the harder case)."""
    p = make()
    opt = torch.optim.AdamW(p.parameters(), lr=1e-2, weight_decay=0.1)
    for _ in range(3):  # build up momentum in every group first
        opt.zero_grad(set_to_none=True)
        rl_loss(p, batch()).backward()
        opt.step()
    before = {n: q.detach().clone() for n, q in p.named_parameters()}
    for q in p.parameter_groups()["primitives"]:
        q.requires_grad_(False)
    for _ in range(3):
        opt.zero_grad(set_to_none=True)
        rl_loss(p, batch()).backward()
        opt.step()
    prim = {n for n, _ in p.primitives.named_parameters(prefix="primitives")}
    for n, q in p.named_parameters():
        assert torch.equal(q, before[n]) == (n in prim), n


def test_auxiliary_loss_zero_for_mcp_and_regularizes_for_hat() -> None:
    obs = batch()
    p = make()
    step = p.act(obs, {})
    loss, m = p.auxiliary_loss(obs, p.evaluate(obs, step.actions, step.extras))
    assert loss.item() == 0.0 and not loss.requires_grad
    assert {"hat/pairwise_kl", "hat/dr", "hat/ur"} <= set(m) and not m["hat/pairwise_kl"].requires_grad
    h = make(alpha=0.1, beta=0.1)
    loss, m = h.auxiliary_loss(obs, h.evaluate(obs, step.actions, step.extras))
    assert loss.item() == pytest.approx(-0.1 * (m["hat/dr"] + m["hat/ur"]).item(), rel=1e-5)
    loss.backward()
    groups = h.parameter_groups()
    assert sum(q.grad.abs().sum() for q in groups["primitives"] if q.grad is not None) > 0  # DR
    assert sum(q.grad.abs().sum() for q in groups["gating"] if q.grad is not None) > 0  # UR
    assert all(q.grad is None for q in groups["critic"])


def test_rollout_diagnostics() -> None:
    w = torch.rand(5, 3, K)
    d = make().rollout_diagnostics({"weights": w})
    for i in range(K):
        assert d[f"hat/weight_{i}"] == pytest.approx(w[..., i].mean().item(), rel=1e-6)
    p = torch.softmax(w.reshape(-1, K), -1)
    assert d["hat/weight_entropy"] == pytest.approx(-(p * p.log()).sum(-1).mean().item(), rel=1e-6)
    assert 0 <= d["hat/weight_entropy_normalized"] <= np.log(K)


def test_reset_gating_changes_only_the_gating() -> None:
    p = make()
    with torch.no_grad():  # as after training: nonzero biases everywhere
        for q in p.parameters():
            q.add_(0.1 * torch.randn_like(q))
    before = {n: q.detach().clone() for n, q in p.named_parameters()}
    rng = torch.get_rng_state()
    p.reset_gating(generator_seed=7)
    assert torch.equal(torch.get_rng_state(), rng)  # a seeded reset leaves the global RNG alone
    for n, q in p.named_parameters():
        assert torch.equal(q, before[n]) == (not n.startswith("gating.")), n
    again = {n: q.detach().clone() for n, q in p.named_parameters()}
    p.reset_gating(generator_seed=7)
    assert all(torch.equal(q, again[n]) for n, q in p.named_parameters())
    w = p.act(batch(), {}).extras["weights"]
    assert torch.allclose(w, torch.full_like(w, 0.5), atol=0.05)  # back to the initial near-uniform gating


def test_load_primitives_and_compatibility_errors() -> None:
    src = make(seed=1)
    dst = MCPPolicy(*spaces(goal=5), CompositeConfig(**SMALL))  # another task: the goal may change size
    critic_before = [q.detach().clone() for q in dst.critic.parameters()]
    dst.load_primitives(src)
    for a, b in zip(dst.primitives.parameters(), src.primitives.parameters(), strict=True):
        assert torch.equal(a, b)
    assert all(torch.equal(a, b) for a, b in zip(dst.critic.parameters(), critic_before, strict=True))
    with pytest.raises(ValueError, match="state has 9 dims, this task's 7"):
        MCPPolicy(*spaces(state=S), CompositeConfig(**SMALL)).check_compatible(
            MCPPolicy(*spaces(state=9), CompositeConfig(**SMALL)))
    with pytest.raises(ValueError, match="action has 4 dims"):
        make().check_compatible(MCPPolicy(*spaces(act=4), CompositeConfig(**SMALL)))
    with pytest.raises(ValueError, match="primitives"):
        make().check_compatible(make(n_primitives=K + 1))
    with pytest.raises(ValueError, match="primitive_trunk"):
        make().check_compatible(make(primitive_trunk=(32,)))
    with pytest.raises(ValueError, match="not an MCPPolicy"):
        make().check_compatible(GaussianPolicy(*spaces()))


def test_box_observation_gates_on_the_state_alone() -> None:
    torch.manual_seed(0)
    p = MCPPolicy(gym.spaces.Box(-np.inf, np.inf, (S,), np.float32), spaces()[1], CompositeConfig(**SMALL))
    assert "goal" not in p.gating
    step = p.act(torch.randn(B, S), {})
    assert step.actions.shape == (B, A) and torch.isfinite(step.log_prob).all()
    with pytest.raises(TypeError, match="Box observation"):
        p.act(batch(), {})


def test_load_primitives_from_a_checkpoint_state_dict() -> None:
    import io

    src = make(seed=2)
    buf = io.BytesIO()
    torch.save(src.state_dict(), buf)
    buf.seek(0)
    sd = torch.load(buf)
    dst = MCPPolicy(*spaces(goal=3), CompositeConfig(**SMALL))
    gating_before = [q.detach().clone() for q in dst.gating.parameters()]
    dst.load_primitives(sd)
    for a, b in zip(dst.primitives.parameters(), src.primitives.parameters(), strict=True):
        assert torch.equal(a, b)
    assert all(torch.equal(a, b) for a, b in zip(dst.gating.parameters(), gating_before, strict=True))
    with pytest.raises(ValueError, match="state has 7 dims, this task's 9"):
        MCPPolicy(*spaces(state=9), CompositeConfig(**SMALL)).load_primitives(sd)
    with pytest.raises(ValueError, match="action has 3 dims, this task's 5"):
        MCPPolicy(*spaces(act=5), CompositeConfig(**SMALL)).load_primitives(sd)
    with pytest.raises(ValueError, match="log-std bounds"):
        make(log_std_min=-5.0).load_primitives(sd)
    with pytest.raises(ValueError, match="no MCP primitives"):
        dst.load_primitives(GaussianPolicy(*spaces()).state_dict())
    no_trunk = make(primitive_trunk=())  # the sizes are read from the branch when there is no trunk
    with pytest.raises(ValueError, match="state has 9 dims, this task's 7"):
        no_trunk.load_primitives(
            MCPPolicy(*spaces(state=9), CompositeConfig(**{**SMALL, "primitive_trunk": ()})).state_dict())


@pytest.mark.parametrize("group", ["primitives", "gating", "critic"])
def test_reset_group_touches_only_that_group(group: str) -> None:
    p = make()
    with torch.no_grad():
        for q in p.parameters():
            q.add_(0.1 * torch.randn_like(q))
    before = {n: q.detach().clone() for n, q in p.named_parameters()}
    p.reset_group(group)
    for n, q in p.named_parameters():
        assert torch.equal(q, before[n]) == (not n.startswith(group + ".")), n
    if group == "primitives":  # back to the initial log-std
        _, log_std = p.primitive_params(batch()["state"])
        assert torch.allclose(log_std, torch.zeros_like(log_std), atol=0.05)
    with pytest.raises(ValueError, match="cannot reset"):
        p.reset_group("actor")


def test_the_composites_gradient_is_the_exact_one() -> None:
    """Every parameter's gradient of ``mean log_prob + 0.3 mean entropy`` (primitive stds apart, gates apart, so
    that every path carries a gradient: the gates' through the composite's mean and std, the log-stds' through its
    std and its mean's precision weights) equals that of MCP's product of Gaussians computed directly (precision
    ``sum w / sigma^2``), nothing detached."""
    obs = batch()
    kw = {"state_dependent_std": False, "log_std_init": -1.0}
    p = make(**kw)
    with torch.no_grad():
        p.primitives["log_std"].pre.copy_(torch.linspace(-0.8, 0.8, K * A).view(K, A, 1))
        p.gating["head"].layers[-1].bias.copy_(torch.linspace(-1.0, 1.0, K))
    actions = p.act(obs, {}).actions.detach()
    p.zero_grad(set_to_none=True)
    ev = p.evaluate(obs, actions, {})
    (ev.log_prob.mean() + 0.3 * ev.entropy.mean()).backward()

    ref = make(**kw)
    ref.load_state_dict(p.state_dict())
    ref.zero_grad(set_to_none=True)
    s, g = obs["state"], obs["goal"]
    mu, log_std = ref.primitive_params(s)
    w, inv_var = torch.sigmoid(ref.gating_logits(s, g))[..., None], torch.exp(-2.0 * log_std)
    prec = (w * inv_var).sum(1)
    dist = Normal((w * inv_var * mu).sum(1) / prec, prec.rsqrt())
    torch.testing.assert_close(ev.log_prob, dist.log_prob(actions).sum(-1).detach(), rtol=1e-5, atol=1e-5)
    (dist.log_prob(actions).sum(-1).mean() + 0.3 * dist.entropy().sum(-1).mean()).backward()
    got = {n: q.grad for n, q in p.named_parameters() if q.grad is not None}
    for n, q in ref.named_parameters():
        if n.startswith(("primitives.", "gating.")):
            torch.testing.assert_close(got[n], q.grad, rtol=1e-4, atol=1e-6, msg=n)
    assert torch.count_nonzero(got["primitives.log_std.pre"]) > 0
    assert any(torch.count_nonzero(got[n]) > 0 for n in got if n.startswith("gating."))


def test_normalized_gates_mix_the_primitives_but_do_not_set_the_sharpness() -> None:
    """``gating_normalized``: the composite is MCP's product with the gates rescaled to sum ``k * w0`` (against
    the numerical product rule); with equal primitive stds its std is the same whatever the gates are; at
    initialization it equals MCP's rule; UR and the logged weights see the gates as they are."""
    obs = batch()
    p = make(state_dependent_std=False, log_std_init=-1.0, gating_normalized=True, gating_init_weight=0.6)
    plain = make(state_dependent_std=False, log_std_init=-1.0, gating_init_weight=0.6)
    plain.load_state_dict(p.state_dict())
    a = p.act(obs, {}, deterministic=True)
    torch.testing.assert_close(a.actions, plain.act(obs, {}, deterministic=True).actions)  # gates all ~0.6
    with torch.no_grad():
        p.gating["head"].layers[-1].bias.copy_(torch.linspace(-3.0, 3.0, K))
        p.primitives["log_std"].pre.copy_(torch.linspace(-0.5, 0.5, K * A).view(K, A, 1))
    s, g = obs["state"], obs["goal"]
    actions = p.act(obs, {}).actions
    ev = p.evaluate(obs, actions, {})
    with torch.no_grad():
        mu, log_std = p.primitive_params(s)
        w = torch.sigmoid(p.gating_logits(s, g))
        torch.testing.assert_close(ev.extras["weights"], w)
        w_hat = (K * 0.6 * w / w.sum(-1, keepdim=True))[..., None]
        inv_var = torch.exp(-2.0 * log_std)
        prec = (w_hat * inv_var).sum(1)
        ref = Normal((w_hat * inv_var * mu).sum(1) / prec, prec.rsqrt())
        torch.testing.assert_close(ev.log_prob, ref.log_prob(actions).sum(-1), rtol=1e-5, atol=1e-5)
        # equal primitive stds: the composite's std is sigma / sqrt(k w0) at any gates
        p.primitives["log_std"].pre.zero_()
        sigma = p.primitive_params(s)[1][0, 0, 0]
        for bias in (-5.0, 0.0, 5.0):
            p.gating["head"].layers[-1].bias.fill_(bias)
            ent = p.evaluate(obs, actions, {}).entropy
            expect = A * (sigma - 0.5 * math.log(K * 0.6) + 0.5 * (1 + math.log(2 * math.pi)))
            torch.testing.assert_close(ent, torch.full_like(ent, float(expect)), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="gating_normalized"):
        make(gating_normalized=1)  # type: ignore[arg-type]
