"""The closed-form numpy gradients (MLP backward, PPO loss, flat policy) against autograd, and the engine's
two gradient paths against each other."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from hatrl.algos.losses import ppo_loss, ppo_loss_grads
from hatrl.policies.gaussian import GaussianPolicy
from hatrl.policies.mcp import MCPPolicy
from hatrl.policies.networks import mlp
from hatrl.train import build
from tests.conftest import tiny_config


@pytest.mark.parametrize("activation", ["tanh", "relu", "elu"])
@pytest.mark.parametrize("out_dim", [3, None])
def test_mlp_backward_numpy_matches_autograd(activation: str, out_dim: int | None) -> None:
    torch.manual_seed(0)
    net = mlp(7, (32, 16), out_dim, activation)
    x = torch.randn(9, 7) * 2
    out = net(x)
    g_out = torch.randn_like(out)
    (out * g_out).sum().backward()
    got_out, inputs = net.forward_keep_numpy(x.numpy())
    np.testing.assert_allclose(got_out, out.detach().numpy(), rtol=1e-5, atol=1e-6)
    grads = {q: np.full(q.shape, np.nan, np.float32) for q in net.parameters()}  # every entry must be written
    net.backward_numpy(inputs, got_out, g_out.numpy(), grads)
    for name, q in net.named_parameters():
        np.testing.assert_allclose(grads[q], q.grad.numpy(), rtol=1e-4, atol=1e-6, err_msg=name)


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


@pytest.mark.parametrize("dict_obs", [False, True])
def test_gaussian_loss_grads_numpy_matches_autograd(dict_obs: bool) -> None:
    torch.manual_seed(0)
    if dict_obs:
        space = gym.spaces.Dict({"state": gym.spaces.Box(-1, 1, (6,)), "goal": gym.spaces.Box(-1, 1, (2,))})
        obs = {"state": torch.randn(32, 6), "goal": torch.randn(32, 2)}
    else:
        space = gym.spaces.Box(-1, 1, (6,))
        obs = torch.randn(32, 6)
    pol = GaussianPolicy(space, gym.spaces.Box(-1, 1, (3,)), log_std_init=-0.5)
    assert pol.supports_numpy_grads()
    actions = torch.randn(32, 3) * 0.6
    with torch.no_grad():
        ev0 = pol.evaluate(obs, actions, {})
    g = torch.Generator().manual_seed(1)
    data = {"old_log_prob": ev0.log_prob + 0.3 * torch.randn(32, generator=g),
            "advantages": torch.randn(32, generator=g), "old_value": ev0.value + 0.1 * torch.randn(32, generator=g),
            "returns": torch.randn(32, generator=g)}
    kw = dict(clip_coef=0.2, clip_vloss=True, vf_coef=0.5, ent_coef=0.01, norm_adv=True)
    ev = pol.evaluate(obs, actions, {})
    loss, metrics = ppo_loss(ev.log_prob, data["old_log_prob"], data["advantages"], ev.value, data["old_value"],
                             data["returns"], ev.entropy, **kw)
    loss.backward()
    np_data = {k: v.numpy() for k, v in data.items()}
    grads = {q: np.full(q.shape, np.nan, np.float32) for q in pol.parameters()}
    np_obs = {k: v.numpy() for k, v in obs.items()} if dict_obs else obs.numpy()
    total, got = pol.loss_grads_numpy(
        np_obs, actions.numpy(), {},
        lambda lp, ent, v: ppo_loss_grads(lp, np_data["old_log_prob"], np_data["advantages"], v,
                                          np_data["old_value"], np_data["returns"], ent, **kw), grads)
    assert total == pytest.approx(float(loss.detach()), rel=1e-5)
    for k, v in metrics.items():
        assert got[k] == pytest.approx(float(v), rel=1e-4, abs=1e-6), k
    for name, q in pol.named_parameters():
        np.testing.assert_allclose(grads[q], q.grad.numpy(), rtol=1e-4, atol=1e-6, err_msg=name)


def test_policies_that_change_the_loss_use_autograd() -> None:
    class WithAux(GaussianPolicy):
        def auxiliary_loss(self, obs, ev):
            return ev.value.mean(), {}

    box = gym.spaces.Box(-1, 1, (4,))
    assert not WithAux(box, gym.spaces.Box(-1, 1, (2,))).supports_numpy_grads()
    assert not GaussianPolicy(box, gym.spaces.Box(-1, 1, (2,))).double().supports_numpy_grads()  # float32 only
    mcp = MCPPolicy(gym.spaces.Dict({"state": box, "goal": gym.spaces.Box(-1, 1, (2,))}), gym.spaces.Box(-1, 1, (2,)))
    assert not mcp.supports_numpy_grads()
    with pytest.raises(NotImplementedError, match="autograd"):
        mcp.loss_grads_numpy({}, np.zeros((1, 2), np.float32), {}, None, {})


def _updated(numpy_grads: bool, schedule=None, task: str = "InvertedPendulum-v5"):
    engine, envs = build(tiny_config(task, total_steps=64 * 4, n_envs=2, ppo={"clip_vloss": True}))
    engine.numpy_grads = numpy_grads
    if schedule is not None:
        engine.schedule = schedule
    engine.reset(0)
    metrics = [engine.iterate() for _ in range(2)]
    envs.close()
    return engine, metrics


@pytest.mark.parametrize("task", ["InvertedPendulum-v5", "hatrl_test/DictCounter-v0"])
def test_engine_numpy_and_autograd_updates_agree(task: str) -> None:
    """Two updates (the second from the first's rollout policy): parameters, Adam moments and logged metrics
    agree to float32 rounding, and the shuffles drawn are the same (the torch RNG ends in the same state)."""
    a, ma = _updated(True, task=task)
    b, mb = _updated(False, task=task)
    for (name, p), q in zip(a.policy.named_parameters(), b.policy.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=2e-6, msg=name)
        for k in ("exp_avg", "exp_avg_sq"):
            torch.testing.assert_close(a.optimizer.state[p][k], b.optimizer.state[q][k], rtol=1e-3, atol=1e-9)
    for x, y in zip(ma, mb, strict=True):
        for k in ("train/policy_loss", "train/value_loss", "train/approx_kl", "train/grad_norm"):
            assert x[k] == pytest.approx(y[k], rel=1e-3, abs=1e-6), k
