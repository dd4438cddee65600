"""Every fast path (hatrl.kernels) against the plain one: the numpy networks against their torch forward and
autograd, the closed-form losses against autograd, the policies' kernels (inference and the loss's gradient)
against their torch methods, and the engine's kernels modes against each other."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from hatrl import kernels
from hatrl.algos.losses import ppo_loss
from hatrl.algos.regularizers import hat_regularizer_loss
from hatrl.algos.schedules import Fixed
from hatrl.config import PPOConfig
from hatrl.errors import ConfigError
from hatrl.kernels import kernels_for
from hatrl.kernels.composite import CompositeKernels
from hatrl.kernels.flat import FlatKernels
from hatrl.kernels.losses import diversity_grads, ppo_loss_grads, utilization_grads
from hatrl.kernels.nets import NumpyBatchedMLP, NumpyMLP, SideBySideNumpy
from hatrl.policies.composite_config import CompositeConfig
from hatrl.policies.gaussian import GaussianPolicy
from hatrl.policies.mcp import MCPPolicy
from hatrl.policies.networks import BatchedMLP, mlp
from hatrl.train import build
from tests.conftest import tiny_config

# ------------------------------------------------------------------ networks


@pytest.mark.parametrize("activation", ["tanh", "relu", "elu"])
@pytest.mark.parametrize("out_dim", [3, None])
def test_numpy_mlp_forward_and_backward_match_torch(activation: str, out_dim: int | None) -> None:
    torch.manual_seed(0)
    net = mlp(7, (32, 16), out_dim, activation)
    x = torch.randn(9, 7, requires_grad=True)
    out = net(x * 2)
    g_out = torch.randn_like(out)
    (out * g_out).sum().backward()
    x_np = (x * 2).detach().numpy()
    x_before = x_np.copy()
    fast = NumpyMLP(net)
    np.testing.assert_allclose(fast.forward(x_np), out.detach().numpy(), rtol=1e-5, atol=1e-6)
    got_out, inputs = fast.forward_keep(x_np)
    np.testing.assert_array_equal(x_np, x_before)  # the input is not written to
    np.testing.assert_allclose(got_out, out.detach().numpy(), rtol=1e-5, atol=1e-6)
    grads = {q: np.full(q.shape, np.nan, np.float32) for q in net.parameters()}  # every entry must be written
    d_x = fast.backward(inputs, got_out, g_out.numpy(), grads, input_grad=True)
    for name, q in net.named_parameters():
        np.testing.assert_allclose(grads[q], q.grad.numpy(), rtol=1e-4, atol=1e-6, err_msg=name)
    np.testing.assert_allclose(d_x, x.grad.numpy() / 2, rtol=1e-4, atol=1e-6)


def test_numpy_mlp_follows_in_place_updates_and_new_storage() -> None:
    torch.manual_seed(0)
    net = mlp(4, (8,), 2, "tanh")
    fast = NumpyMLP(net)
    x = np.random.default_rng(0).standard_normal((3, 4)).astype(np.float32)
    before = fast.forward(x).copy()
    with torch.no_grad():
        net.layers[0].weight.add_(0.5)  # in place (as Adam): the cached views see it
    np.testing.assert_allclose(fast.forward(x), net(torch.from_numpy(x)).detach().numpy(), rtol=1e-5, atol=1e-6)
    assert not np.allclose(fast.forward(x), before)
    net.layers[1].weight = torch.nn.Parameter(torch.zeros(2, 8))  # new storage: the views are rebuilt
    net.layers[1].bias = torch.nn.Parameter(torch.ones(2))
    np.testing.assert_array_equal(fast.forward(x), np.ones((3, 2), np.float32))


@pytest.mark.parametrize("hidden", [(), (6,), (6, 5)])
@pytest.mark.parametrize("activation", ["relu", "tanh"])
def test_numpy_batched_mlp_forward_and_backward_match_torch(hidden: tuple, activation: str) -> None:
    torch.manual_seed(0)
    net = BatchedMLP(3, 7, hidden, 4, activation, out_gain=0.5, fused_first_layer=True)
    with torch.no_grad():
        for b in net.biases:
            b.normal_()
    x = torch.randn(5, 7, requires_grad=True)
    out = net(x)  # [k, B, out]
    g_out = torch.randn_like(out)
    (out * g_out).sum().backward()
    fast = NumpyBatchedMLP(net)
    got, inputs = fast.forward_keep(x.detach().numpy())
    np.testing.assert_allclose(got, out.detach().numpy(), rtol=1e-5, atol=1e-6)
    grads = {q: np.full(q.shape, np.nan, np.float32) for q in net.parameters()}
    d_x = fast.backward(inputs, np.ascontiguousarray(g_out.numpy()), grads)
    for name, q in net.named_parameters():
        np.testing.assert_allclose(grads[q], q.grad.numpy(), rtol=1e-4, atol=1e-6, err_msg=name)
    np.testing.assert_allclose(d_x, x.grad.numpy(), rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("activation", ["tanh", "relu"])
@pytest.mark.parametrize("out_dim", [3, None])
@pytest.mark.parametrize("wide", [False, True])  # True: equal blocks of STACK_MIN_WIDTH, one stacked product
def test_side_by_side_numpy_equals_each_mlp_and_follows_every_change(activation: str, out_dim: int | None,
                                                                     wide: bool) -> None:
    from hatrl.kernels.nets import STACK_MIN_WIDTH
    from hatrl.kernels.optim import adam_step

    torch.manual_seed(0)
    if wide:
        w = STACK_MIN_WIDTH
        a, b = mlp(7, (w, w), out_dim, activation), mlp(7, (w, w), 1 if out_dim else None, activation)
    else:
        a, b = mlp(7, (32, 16), out_dim, activation), mlp(7, (8, 5), 1 if out_dim else None, activation)
    extra = torch.nn.Parameter(torch.randn(3))
    net = SideBySideNumpy([a, b], [extra], derive=lambda t: t[0] * 2)
    net(np.zeros((1, 7), np.float32))
    assert [stacked for stacked, _, _ in net._plan][1] == wide
    x = np.random.default_rng(0).standard_normal((4, 7)).astype(np.float32)

    def check() -> None:
        got = net(x)
        ref = np.concatenate([a(torch.from_numpy(x)).detach().numpy(), b(torch.from_numpy(x)).detach().numpy()], 1)
        assert got.dtype == np.float32 and got.shape == ref.shape
        # float32 rounding of sums over 128 inputs, near-zero outputs: ~1e-6 absolute apart
        np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5 if wide else 1e-6)
        np.testing.assert_array_equal(net.derived, extra.detach().numpy() * 2)

    check()
    with torch.no_grad():
        b.layers[1].weight.mul_(3.0)  # in place, as Adam: the version counter moves
        extra.add_(1.0)
    check()
    a.load_state_dict({k: torch.randn_like(v) for k, v in a.state_dict().items()})
    check()
    a.layers[0].weight = torch.nn.Parameter(torch.zeros(a.layers[0].out_features, 7))  # a new Parameter
    check()
    params = [*a.parameters(), *b.parameters()]  # the engine's optimizer step (fused Adam moves no version)
    opt = torch.optim.Adam(params, lr=0.1, fused=True)
    for fast in (False, True):  # the first step initializes Adam's state through opt.step()
        (a(torch.from_numpy(x)).sum() + b(torch.from_numpy(x)).sum()).backward()
        adam_step(opt, params, fast=fast)
        check()
    with pytest.raises(ValueError, match="one depth"):
        SideBySideNumpy([a, mlp(7, (8,), 1, activation)])


# ------------------------------------------------------------------ losses


def _loss_inputs(seed: int, b: int = 64) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    old_lp = torch.randn(b, generator=g)
    # log-ratios over [-0.6, 0.6]: ratios below, inside and above a 0.2 clip range; a quarter exactly 0 (r = 1).
    log_ratio = (torch.rand(b, generator=g) - 0.5) * 1.2
    log_ratio[: b // 4] = 0.0
    old_v = torch.randn(b, generator=g)
    new_v = old_v + (torch.rand(b, generator=g) - 0.5)
    new_v[: b // 4] = old_v[: b // 4]  # a value-clipping tie (both squared errors equal)
    return {"new_log_prob": old_lp + log_ratio, "old_log_prob": old_lp, "advantages": torch.randn(b, generator=g),
            "new_value": new_v, "old_value": old_v, "returns": old_v + torch.randn(b, generator=g),
            "entropy": torch.rand(b, generator=g) + 1.0}


@pytest.mark.parametrize("clip_vloss", [False, True])
@pytest.mark.parametrize("norm_adv", [False, True])
def test_ppo_loss_grads_matches_autograd(clip_vloss: bool, norm_adv: bool) -> None:
    kw = dict(clip_coef=0.2, clip_vloss=clip_vloss, vf_coef=0.5, ent_coef=0.01, norm_adv=norm_adv)
    for seed in range(3):
        data = _loss_inputs(seed)
        leaves = {k: data[k].clone().requires_grad_(True) for k in ("new_log_prob", "new_value", "entropy")}
        loss, metrics = ppo_loss(**{**data, **leaves}, **kw)
        loss.backward()
        total, got_metrics, d_lp, d_ent, d_v = ppo_loss_grads(**{k: v.numpy() for k, v in data.items()}, **kw)
        assert total == pytest.approx(float(loss.detach()), rel=1e-5, abs=1e-7)
        assert got_metrics.keys() == metrics.keys()
        for k, v in metrics.items():
            assert got_metrics[k] == pytest.approx(float(v), rel=1e-5, abs=1e-7), k
        for name, got in (("new_log_prob", d_lp), ("entropy", d_ent), ("new_value", d_v)):
            assert got.dtype == np.float32 and got.shape == data[name].shape
            np.testing.assert_allclose(got, leaves[name].grad.numpy(), rtol=1e-5, atol=1e-8, err_msg=name)


def test_ppo_loss_grads_clipped_ratio_has_no_policy_gradient() -> None:
    """Where the clipped term is the larger loss (r outside the range, on the side the advantage pushes), the
    gradient through the log-prob is exactly 0; inside the range it is -A r / B."""
    r = np.array([1.5, 0.5, 1.0, 1.1], np.float32)
    adv = np.array([1.0, -1.0, 2.0, -1.0], np.float32)
    zeros = np.zeros(4, np.float32)
    _, _, d_lp, _, _ = ppo_loss_grads(np.log(r), zeros, adv, zeros, zeros, zeros, zeros, clip_coef=0.2,
                                      clip_vloss=False, vf_coef=0.5, ent_coef=0.0, norm_adv=False)
    np.testing.assert_allclose(d_lp, [0.0, 0.0, -2.0 * 1.0 / 4, 1.0 * 1.1 / 4], rtol=1e-6)


@pytest.mark.parametrize("kl_max", [2.0, 0.3, None])
def test_diversity_and_utilization_grads_match_autograd(kl_max: float | None) -> None:
    g = torch.Generator().manual_seed(0)
    b, k, a = 6, 4, 3
    mu = (torch.randn(b, k, a, generator=g) * 0.8).requires_grad_(True)
    log_std = (torch.rand(b, k, a, generator=g) - 1.5).requires_grad_(True)
    w = torch.rand(b, k, generator=g).requires_grad_(True)
    for mode in ("softmax", "normalized"):
        for t in (mu, log_std, w):
            t.grad = None
        loss, metrics = hat_regularizer_loss(mu, log_std, w, alpha=1.0, beta=1.0, kl_max=kl_max, ur_mode=mode)
        loss.backward()
        flat = lambda x: x.detach().numpy().transpose(1, 2, 0).reshape(k, a * b)  # noqa: E731  [k, A * B]
        dr, raw, above, g_m, g_l = diversity_grads(flat(mu), flat(log_std), kl_max, b)
        ur, d_w = utilization_grads(w.detach().numpy(), mode)
        assert dr == pytest.approx(float(metrics["hat/dr"]), rel=1e-5)
        assert raw == pytest.approx(float(metrics["hat/pairwise_kl"]), rel=1e-5)
        assert above == pytest.approx(float(metrics["hat/dr_above_bound"]), abs=1e-6)
        assert ur == pytest.approx(float(metrics["hat/ur"]), rel=1e-6)
        # the loss is -DR - UR
        np.testing.assert_allclose(-g_m, flat(mu.grad), rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(-g_l, flat(log_std.grad), rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(-d_w, w.grad.numpy(), rtol=1e-4, atol=1e-7)
    assert 0.0 < above < 1.0 or kl_max != 0.3  # the small bound has terms on both sides


# ------------------------------------------------------------------ the policies' kernels


S, G, A, K = 7, 2, 3, 4
SMALL = dict(n_primitives=K, primitive_trunk=(32, 16), primitive_branch=(16,), gating_state_hidden=(16,),
             gating_goal_hidden=(8,), gating_hidden=(16,), critic_hidden=(16,))


def _spaces(goal: bool = True) -> tuple[gym.Space, gym.spaces.Box]:
    box = lambda n: gym.spaces.Box(-np.inf, np.inf, (n,), np.float32)  # noqa: E731
    obs = gym.spaces.Dict({"state": box(S), "goal": box(G)}) if goal else box(S)
    return obs, gym.spaces.Box(-1, 1, (A,), np.float32)


def _obs(space: gym.Space, n: int, seed: int = 1) -> dict[str, torch.Tensor] | torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    if isinstance(space, gym.spaces.Dict):
        return {k: torch.randn(n, *v.shape, generator=g) for k, v in space.spaces.items()}
    return torch.randn(n, *space.shape, generator=g)


def _np(obs):
    return {k: v.numpy() for k, v in obs.items()} if isinstance(obs, dict) else obs.numpy()


MCP_CASES = {
    "encoders+branch": {},
    "default-shape": {"gating_state_hidden": (), "gating_goal_hidden": (), "primitive_branch": ()},
    "tanh-no-cap": {"activation": "tanh", "composite_log_std_max": None},
    "elu": {"activation": "elu"},
    "param-std": {"state_dependent_std": False, "log_std_init": -1.3},
    "param-std-default-shape": {"state_dependent_std": False, "gating_state_hidden": (), "gating_goal_hidden": (),
                                "primitive_branch": ()},
    "gating-normalized": {"state_dependent_std": False, "gating_normalized": True, "gating_init_weight": 0.7},
    "gating-normalized-state-std": {"gating_normalized": True},
    # the primitives, the gating and the critic of one depth and activation: acting runs them side by side
    "side-by-side": {"primitive_trunk": (16, 16), "primitive_branch": (), "gating_state_hidden": (),
                     "gating_goal_hidden": (), "gating_hidden": (16, 16), "critic_hidden": (16, 16),
                     "activation": "relu", "critic_activation": "relu"},
    "side-by-side-stacked-param-std": {"primitive_trunk": (128, 128), "primitive_branch": (), "gating_state_hidden": (),
                                       "gating_goal_hidden": (), "gating_hidden": (128, 128),
                                       "critic_hidden": (128, 128), "activation": "tanh", "critic_activation": "tanh",
                                       "state_dependent_std": False, "gating_normalized": True},
}


def _mcp(goal: bool = True, **kw) -> MCPPolicy:
    torch.manual_seed(0)
    p = MCPPolicy(*_spaces(goal), CompositeConfig(**{**SMALL, **kw}))
    with torch.no_grad():  # push some gates near 0 and others near 1, so the log-space composite is exercised
        p.gating["head"].layers[-1].bias.copy_(torch.tensor([-30.0, 8.0, 0.0, -3.0]))
        for q in p.primitives.parameters():  # as after training: nonzero biases, stds apart
            q.add_(0.05 * torch.randn_like(q))
    return p


def _check_act(pol, kern, obs) -> None:
    for det in (False, True):
        torch.manual_seed(9)
        with torch.no_grad():
            ref = pol.act(obs, {}, deterministic=det)  # the plain path
            ref_value = pol.value(obs, {})
        rng_after = torch.get_rng_state()
        torch.manual_seed(9)
        got = kern.act(_np(obs), {}, deterministic=det)  # the kernels, the same draws
        value = kern.value(_np(obs), {})
        assert torch.equal(torch.get_rng_state(), rng_after), "the kernels drew other noise"
        pairs = [(got.actions, ref.actions), (got.log_prob, ref.log_prob), (got.value, ref.value),
                 (torch.from_numpy(value), ref_value)]
        pairs += [(got.extras[k], ref.extras[k]) for k in ref.extras]
        assert got.extras.keys() == ref.extras.keys()
        for a, b in pairs:
            assert a.dtype == torch.float32 and a.shape == b.shape
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
        ev = pol.evaluate(obs, got.actions, {})  # what the update computes for the stored action
        torch.testing.assert_close(ev.log_prob.detach(), got.log_prob, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("case", list(MCP_CASES))
def test_composite_act_kernel_equals_the_torch_path(case: str) -> None:
    pol = _mcp(**MCP_CASES[case])
    kern = kernels_for(pol, "numpy")
    assert isinstance(kern, CompositeKernels) and kern.has_grads
    assert (kern.side_by_side is not None) == case.startswith("side-by-side")  # which path acting takes
    _check_act(pol, kern, _obs(_spaces()[0], 4))
    _check_act(pol, kern, _obs(_spaces()[0], 1))  # the rollout's batch of one


@pytest.mark.parametrize("goal", [True, False])
def test_composite_side_by_side_acting_follows_every_change_of_the_networks(goal: bool) -> None:
    from hatrl.kernels.optim import adam_step

    torch.manual_seed(0)
    pol = MCPPolicy(*_spaces(goal), CompositeConfig(**{**SMALL, **MCP_CASES["side-by-side"]}))
    kern = kernels_for(pol, "numpy")
    obs = _obs(_spaces(goal)[0], 3)
    assert kern.side_by_side is not None
    _check_act(pol, kern, obs)
    with torch.no_grad():  # in place, as the optimizer: each network in turn
        pol.primitives["trunk"].layers[1].weight.mul_(1.5)
        pol.gating["head"].layers[0].bias.add_(0.3)
        pol.critic.layers[-1].weight.mul_(-2.0)
    _check_act(pol, kern, obs)
    pol.reset_group("gating")
    _check_act(pol, kern, obs)  # re-initialized (a transfer's fresh gating)
    pol.load_state_dict({k: v + 0.01 * torch.randn_like(v) for k, v in pol.state_dict().items()})
    _check_act(pol, kern, obs)
    params = list(pol.parameters())  # the engine's fused Adam step, which moves no version counter by itself
    opt = torch.optim.Adam(params, lr=0.05, fused=True)
    for fast in (False, True):
        pol.evaluate(obs, torch.zeros(3, pol.action_dim), {}).log_prob.sum().backward()
        adam_step(opt, params, fast=fast)
        _check_act(pol, kern, obs)
    other = MCPPolicy(*_spaces(goal), CompositeConfig(**{**SMALL, **MCP_CASES["side-by-side"],
                                                          "critic_hidden": (16,)}))
    assert kernels_for(other, "numpy").side_by_side is None  # another depth: the networks one by one


def test_flat_act_kernel_equals_the_torch_path() -> None:
    obs_space = gym.spaces.Dict({"state": gym.spaces.Box(-1, 1, (5,)), "goal": gym.spaces.Box(-1, 1, (2,))})
    pol = GaussianPolicy(obs_space, gym.spaces.Box(-1, 1, (3,)), log_std_init=-0.3)
    kern = kernels_for(pol, "numpy-flat")
    assert isinstance(kern, FlatKernels) and kern.has_grads
    _check_act(pol, kern, _obs(obs_space, 4))


def _loss_data(ev, n: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    return {"old_log_prob": ev.log_prob.detach() + 0.3 * torch.randn(n, generator=g),
            "advantages": torch.randn(n, generator=g),
            "old_value": ev.value.detach() + 0.1 * torch.randn(n, generator=g), "returns": torch.randn(n, generator=g)}


def _compare_grads(pol, kern, obs, actions, trainable, kw, extras=None) -> None:
    """The kernels' loss and gradient of the trainable groups against autograd of the policy's loss (``extras``:
    the minibatch's stored extras, for a policy whose loss reads them; a parameter autograd gives no gradient,
    e.g. an option no row ran, must get zeros)."""
    extras = extras or {}
    with torch.no_grad():
        ev0 = pol.evaluate(obs, actions, extras)
    n = actions.shape[0]
    data = _loss_data(ev0, n)
    pol.zero_grad(set_to_none=True)
    ev = pol.evaluate(obs, actions, extras)
    loss, metrics = ppo_loss(ev.log_prob, data["old_log_prob"], data["advantages"], ev.value, data["old_value"],
                             data["returns"], ev.entropy, **kw)
    aux, aux_metrics = pol.auxiliary_loss(obs, ev)
    (loss + aux).backward()
    metrics = {**metrics, **aux_metrics}
    d = {k: v.numpy() for k, v in data.items()}
    grads = {q: np.full(q.shape, np.nan, np.float32) for q in pol.parameters()}
    total, got = kern.loss_grads(
        _np(obs), actions.numpy(), {k: v.numpy() for k, v in extras.items()},
        lambda lp, ent, v: ppo_loss_grads(lp, d["old_log_prob"], d["advantages"], v, d["old_value"], d["returns"],
                                          ent, **kw), grads, trainable)
    assert total == pytest.approx(float((loss + aux).detach()), rel=1e-5, abs=1e-6)
    assert got.keys() == metrics.keys()
    for k, v in metrics.items():
        assert got[k] == pytest.approx(float(v), rel=1e-4, abs=1e-6), k
    groups = pol.parameter_groups()
    names = {id(q): n for n, q in pol.named_parameters()}
    for g, ps in groups.items():
        for q in ps:
            if g in trainable:
                ref = np.zeros(q.shape, np.float32) if q.grad is None else q.grad.numpy()
                np.testing.assert_allclose(grads[q], ref, rtol=2e-4, atol=2e-6, err_msg=names[id(q)])
            else:
                assert np.isnan(grads[q]).all(), f"frozen {names[id(q)]} was written"


@pytest.mark.parametrize("case", list(MCP_CASES))
@pytest.mark.parametrize("reg", [dict(alpha=0.5, beta=0.3), dict(alpha=0.0, beta=0.0),
                                 dict(alpha=0.5, beta=0.3, kl_max=None, ur_mode="normalized")])
def test_composite_loss_grads_match_autograd(case: str, reg: dict) -> None:
    pol = _mcp(**MCP_CASES[case], **reg)
    kern = kernels_for(pol, "numpy")
    obs = _obs(_spaces()[0], 24)
    with torch.no_grad():
        actions = pol.act(obs, {}).actions
    kw = dict(clip_coef=0.2, clip_vloss=True, vf_coef=0.5, ent_coef=0.01, norm_adv=True)
    _compare_grads(pol, kern, obs, actions, ("primitives", "gating", "critic"), kw)


@pytest.mark.parametrize("trainable", [("gating", "critic"), ("primitives", "critic"), ("critic",)])
@pytest.mark.parametrize("goal", [True, False])
def test_composite_loss_grads_of_some_groups_and_without_a_goal(trainable: tuple, goal: bool) -> None:
    """HAT's transfer alternation trains the gating or the primitives: the kernels backpropagate into those only
    (the frozen groups' buffers are not written); a Box observation (no goal) has a state-only gating."""
    pol = _mcp(goal=goal, alpha=0.2, beta=0.1, state_dependent_std=goal)
    kern = kernels_for(pol, "numpy")
    obs = _obs(_spaces(goal)[0], 16)
    with torch.no_grad():
        actions = pol.act(obs, {}).actions
    kw = dict(clip_coef=0.2, clip_vloss=False, vf_coef=0.5, ent_coef=0.0, norm_adv=True)
    _compare_grads(pol, kern, obs, actions, trainable, kw)


@pytest.mark.parametrize("dict_obs", [False, True])
def test_flat_loss_grads_match_autograd(dict_obs: bool) -> None:
    torch.manual_seed(0)
    space = (gym.spaces.Dict({"state": gym.spaces.Box(-1, 1, (6,)), "goal": gym.spaces.Box(-1, 1, (2,))})
             if dict_obs else gym.spaces.Box(-1, 1, (6,)))
    pol = GaussianPolicy(space, gym.spaces.Box(-1, 1, (3,)), log_std_init=-0.5)
    kw = dict(clip_coef=0.2, clip_vloss=True, vf_coef=0.5, ent_coef=0.01, norm_adv=True)
    for trainable in (("actor", "critic"), ("critic",)):
        _compare_grads(pol, kernels_for(pol, "numpy"), _obs(space, 32), torch.randn(32, 3) * 0.6, trainable, kw)


def test_kernels_modes_and_the_policies_they_apply_to() -> None:
    class WithAux(GaussianPolicy):
        def auxiliary_loss(self, obs, ev):
            return ev.value.mean(), {}

    box = gym.spaces.Box(-1, 1, (4,))
    flat = GaussianPolicy(box, gym.spaces.Box(-1, 1, (2,)))
    mcp = _mcp()
    assert kernels_for(flat, "torch") is None and kernels_for(mcp, "torch") is None
    assert kernels_for(flat, "numpy-flat").has_grads and kernels_for(flat, "numpy").has_grads
    assert not kernels_for(mcp, "numpy-flat").has_grads  # the composite's rollout only: hatrl 0.1's path
    assert kernels_for(mcp, "numpy").has_grads
    assert kernels_for(WithAux(box, gym.spaces.Box(-1, 1, (2,))), "numpy") is None  # changes the loss
    assert kernels_for(GaussianPolicy(box, gym.spaces.Box(-1, 1, (2,))).double(), "numpy") is None  # float32 only
    with pytest.raises(ValueError, match="kernels must be one of"):
        kernels_for(flat, "fast")
    with pytest.raises(ConfigError, match="--kernels must be one of"):
        PPOConfig(kernels="fast")
    with pytest.raises(NotImplementedError, match="autograd"):
        super(FlatKernels, kernels_for(flat, "numpy")).loss_grads({}, np.zeros((1, 2)), {}, None, {}, ())


def test_inference_helper_uses_the_kernels_and_falls_back_to_torch() -> None:
    pol = _mcp()
    obs = _obs(_spaces()[0], 3)
    torch.manual_seed(2)
    got = kernels.act(pol, obs, {}, deterministic=True)
    with torch.no_grad():
        ref = pol.act(obs, {}, deterministic=True)
    torch.testing.assert_close(got.actions, ref.actions, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(got.actions.numpy(),
                                  kernels_for(pol, "numpy").act(_np(obs), {}, True).actions.numpy())


# ------------------------------------------------------------------ the engine


MCP_TINY = {"n_primitives": 3, "primitive_trunk": [16, 16], "gating_hidden": [16], "critic_hidden": [16]}


def _updated(mode: str, task: str = "InvertedPendulum-v5", method: str = "gaussian", policy_kwargs=None,
             method_kwargs=None, schedule=None):
    cfg = tiny_config(task, total_steps=64 * 4, n_envs=2, method=method, policy_kwargs=policy_kwargs or {},
                      method_kwargs=method_kwargs or {}, ppo={"clip_vloss": True, "kernels": mode})
    engine, envs = build(cfg)
    assert engine.kernels_mode == mode
    if schedule is not None:
        engine.schedule = schedule
    engine.reset(0)
    metrics = [engine.iterate() for _ in range(2)]
    envs.close()
    return engine, metrics


def _assert_agree(a, ma, b, mb) -> None:
    for (name, p), q in zip(a.policy.named_parameters(), b.policy.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=2e-6, msg=name)
        if p in a.optimizer.state:
            for k in ("exp_avg", "exp_avg_sq"):
                torch.testing.assert_close(a.optimizer.state[p][k], b.optimizer.state[q][k], rtol=1e-3, atol=1e-9)
        else:
            assert q not in b.optimizer.state
    for x, y in zip(ma, mb, strict=True):
        assert x.keys() == y.keys()
        for k in ("train/policy_loss", "train/value_loss", "train/approx_kl", "train/grad_norm"):
            assert x[k] == pytest.approx(y[k], rel=1e-3, abs=1e-6), k


@pytest.mark.parametrize("task", ["InvertedPendulum-v5", "hatrl_test/DictCounter-v0"])
def test_engine_flat_kernels_and_torch_agree(task: str) -> None:
    """Two updates (the second from the first's rollout policy): parameters, Adam moments and logged metrics
    agree to float32 rounding, the same shuffles and noise drawn."""
    a, ma = _updated("numpy", task=task)
    b, mb = _updated("torch", task=task)
    _assert_agree(a, ma, b, mb)


@pytest.mark.parametrize("std", [True, False])
def test_engine_composite_kernels_and_torch_agree(std: bool) -> None:
    kw = dict(task="hatrl_test/DictCounter-v0", method="hat", policy_kwargs={**MCP_TINY, "state_dependent_std": std},
              method_kwargs={"alpha": 0.05, "beta": 0.05})
    runs = {mode: _updated(mode, **kw) for mode in ("numpy", "numpy-flat", "torch")}
    _assert_agree(*runs["numpy"], *runs["torch"])
    _assert_agree(*runs["numpy-flat"], *runs["torch"])


def test_engine_composite_kernels_keep_a_frozen_group_bit_identical() -> None:
    engine, _ = _updated("numpy", task="hatrl_test/DictCounter-v0", method="hat", policy_kwargs=MCP_TINY,
                         method_kwargs={"alpha": 0.05, "beta": 0.05}, schedule=Fixed(("gating", "critic")))
    fresh, _ = _updated("torch", task="hatrl_test/DictCounter-v0", method="hat", policy_kwargs=MCP_TINY,
                        method_kwargs={"alpha": 0.05, "beta": 0.05}, schedule=Fixed(("critic",)))
    for (name, p), q in zip(engine.policy.primitives.named_parameters(), fresh.policy.primitives.parameters(),
                            strict=True):
        assert torch.equal(p, q), f"frozen {name} moved"  # both never trained: the initial parameters
        assert p not in engine.optimizer.state and p.grad is None


def test_the_cost_model_counts_the_fast_paths() -> None:
    """A sweep's estimates (hatrl.experiments) follow the path its jobs run: the composite on the closed-form
    gradient and 8 envs at FAST_PATH_SPEEDUP's rate, a method without kernels at its default rate."""
    from hatrl.experiments.costs import FAST_PATH_SPEEDUP, THROUGHPUT, throughput
    from hatrl.experiments.jobs import Job, est_seconds

    def job(method: str, kernels: str, n_envs: int) -> Job:
        cfg = tiny_config(method=method, n_envs=n_envs, total_steps=64 * n_envs, ppo={"kernels": kernels})
        return Job(id="x", kind="train", seed=0, config=cfg.to_dict(), steps=10_000)

    slow, fast = est_seconds(job("hat", "numpy-flat", 1)), est_seconds(job("hat", "numpy", 8))
    assert slow == pytest.approx(10_000 / THROUGHPUT["hat"])
    assert slow / fast == pytest.approx(FAST_PATH_SPEEDUP[("numpy", True)]["hat"]) and fast < slow
    # measured at the calibrated settings only (CALIBRATED_SPEEDUP): at the defaults no speed-up is counted
    assert throughput("option-critic", "numpy", 8) == THROUGHPUT["option-critic"]
    assert throughput("hat", "numpy", 4) == throughput("hat", "numpy", 1)  # fewer than 8 envs: not counted
    assert est_seconds(Job(id="r", kind="rollout", seed=0, steps=300)) == pytest.approx(300 / THROUGHPUT["rollout"])


def test_the_cost_model_counts_the_calibrated_settings() -> None:
    """A job at the calibrated networks and minibatch (the standard scale's) is costed at CALIBRATED_SPEEDUP's
    rate for its path; the calibrated learning rate alone costs nothing, nor does a wider network alone."""
    from hatrl.experiments.costs import CALIBRATED_SPEEDUP, THROUGHPUT, is_calibrated
    from hatrl.experiments.jobs import Job, est_seconds
    from hatrl.experiments.scales import CALIBRATED_POLICIES, SCALES
    from hatrl.presets import policy_family

    CALIBRATED_PPO = SCALES["standard-v1"].ppo  # the settings CALIBRATED_SPEEDUP was measured at

    def job(method: str, path: str, n_envs: int, ppo: dict, wide: bool) -> Job:
        kwargs = CALIBRATED_POLICIES[policy_family(method)] if wide else {}
        cfg = tiny_config(method=method, n_envs=n_envs, total_steps=64 * n_envs,
                          ppo={"kernels": path, "minibatch_size": 64, **ppo}, policy_kwargs=dict(kwargs))
        return Job(id="x", kind="train", seed=0, config=cfg.to_dict(), steps=10_000)

    calibrated = {k: v for k, v in CALIBRATED_PPO.items() if k != "kernels"}
    for method, path, n_envs in [("hat", "numpy", 1), ("mcp", "numpy", 8), ("gaussian", "numpy-flat", 1),
                                 ("mlsh", "numpy", 1)]:
        j = job(method, path, n_envs, calibrated, True)
        assert is_calibrated(j.config), method
        factor = CALIBRATED_SPEEDUP[(path, n_envs >= 8)][method]
        assert est_seconds(j) == pytest.approx(10_000 / (THROUGHPUT[method] * factor)), method
    assert CALIBRATED_SPEEDUP[("numpy-flat", False)]["gaussian"] < 1  # the wider flat networks are slower
    for ppo, wide in [({"lr": CALIBRATED_PPO["lr"]}, False), ({}, True), (calibrated, False)]:
        j = job("gaussian", "numpy-flat", 1, ppo, wide)
        assert not is_calibrated(j.config)
        assert est_seconds(j) == pytest.approx(10_000 / THROUGHPUT["gaussian"])
