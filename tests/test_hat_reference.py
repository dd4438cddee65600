"""The one-file HAT reference (:mod:`hatrl.methods.hat_reference`) against the engine that trains it: on the
committed ant pretraining (its primitives, its normalizer, the standard preset's settings) and a rollout of it,
the reference's pre-training loss equals the engine's, its gradient equals both of the engine's (autograd and the
numpy closed form), its transfer start equals ``hatrl transfer``'s and its alternation equals the schedule's."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from hatrl.kernels.losses import ppo_loss_grads
from hatrl.kernels.optim import gradient_buffer
from hatrl.methods import hat_reference as ref
from hatrl.methods.registry import get_method
from hatrl.runs import load_checkpoint, read_config
from hatrl.train import build

PRETRAINED = Path(__file__).resolve().parents[1] / "pretrained/ant/hat"


@pytest.fixture(scope="module")
def engine_and_batch():
    cfg = read_config(PRETRAINED)
    engine, envs = build(cfg, n_envs=1, full_info=False)
    state = load_checkpoint(PRETRAINED)["engine"]
    engine.policy.load_state_dict(state["policy"])
    engine.obs_norm.load_state_dict(state["obs_norm"])
    engine.reset(0)
    engine.obs_norm.load_state_dict(state["obs_norm"])
    engine.obs = engine.obs_norm.normalize(envs.reset(seed=0)[0])
    batch = engine.collect()
    yield engine, batch
    envs.close()


def _minibatch(batch, n: int = 64):
    idx = torch.arange(n) * (batch.size // n)  # states from across the rollout
    obs = {k: v[idx] for k, v in batch.obs.items()}
    mb = {k: getattr(batch, k)[idx] for k in ("actions", "log_probs", "advantages", "values", "returns")}
    return obs, mb, {k: v[idx] for k, v in batch.extras.items()}


def _reference_loss(engine, obs, mb):
    pol, p = engine.policy, engine.p
    assert not p.clip_vloss  # the reference writes the plain value loss, as the standard preset trains
    return ref.pretraining_loss(pol, obs, mb["actions"], mb["log_probs"], mb["advantages"], mb["returns"],
                                alpha=pol.alpha, beta=pol.beta, kl_max=pol.kl_max, clip_coef=p.clip_coef,
                                vf_coef=p.vf_coef, ent_coef=p.ent_coef, norm_adv=p.norm_adv)


def test_the_settings_are_hats_pretraining_at_the_standard_preset(engine_and_batch):
    pol = engine_and_batch[0].policy
    assert (pol.alpha, pol.beta, pol.kl_max) == (0.01, 0.01, 10.0) and pol.gating_normalized
    assert pol.composite_log_std_max is not None and pol.ur_mode == "softmax"


def test_the_reference_loss_and_its_gradient_equal_the_engines_on_both_paths(engine_and_batch):
    engine, batch = engine_and_batch
    pol = engine.policy
    obs, mb, extras = _minibatch(batch)
    params = [q for ps in engine.groups.values() for q in ps]
    names = {id(q): n for n, q in pol.named_parameters()}

    loss, terms = _reference_loss(engine, obs, mb)
    for q in params:
        q.grad = None
    loss.backward()
    want = {names[id(q)]: q.grad.clone() for q in params}
    assert terms["dr"] > 1.0 and 0.0 < terms["ur"] < np.log(pol.n_primitives)  # a pretrained, diverse composite

    loss_kw = dict(clip_coef=engine.p.clip_coef, clip_vloss=False, vf_coef=engine.p.vf_coef,
                   ent_coef=engine.p.ent_coef, norm_adv=engine.p.norm_adv)
    total, _ = engine._grads_autograd(obs, mb, extras, params, loss_kw)  # the engine's torch path
    assert total == pytest.approx(float(loss.detach()), rel=1e-5, abs=1e-6)
    for q in params:
        torch.testing.assert_close(q.grad, want[names[id(q)]], rtol=1e-4, atol=1e-6, msg=names[id(q)])

    kern = engine.kernels  # the fast path the standard scale trains with: the closed-form gradient
    assert kern is not None and kern.has_grads
    grads, _ = gradient_buffer(engine.groups, list(engine.groups))
    np_obs = {k: v.numpy() for k, v in obs.items()}
    np_mb = {k: v.numpy() for k, v in mb.items()}
    total_np, _ = kern.loss_grads(
        np_obs, np_mb["actions"], {k: v.numpy() for k, v in extras.items()},
        lambda lp, ent, v: ppo_loss_grads(lp, np_mb["log_probs"], np_mb["advantages"], v, np_mb["values"],
                                          np_mb["returns"], ent, **loss_kw),
        grads, list(engine.groups))
    assert total_np == pytest.approx(float(loss.detach()), rel=1e-4, abs=1e-5)
    for q in params:
        np.testing.assert_allclose(grads[q], want[names[id(q)]].numpy(), rtol=2e-3, atol=1e-6,
                                   err_msg=names[id(q)])


def test_the_reference_composite_is_the_product_of_the_primitives_densities(engine_and_batch):
    """The reference's precision-weighted rule (the gates rescaled as the policy does) against the numerical
    product ``prod_i pi_i(a) ** w_i`` on a grid, per action dimension."""
    engine, batch = engine_and_batch
    pol = engine.policy
    obs, _, _ = _minibatch(batch, 4)
    with torch.no_grad():
        mu, log_std = ref.primitives(pol, obs["state"])
        w = ref.gates(pol, obs["state"], obs["goal"])
        mean, comp_log_std = ref.compose(pol, mu, log_std, w)
        wn = w / w.sum(-1, keepdim=True) * (pol.n_primitives * pol.gating_init_weight)
        grid = torch.linspace(-3.0, 3.0, 60001, dtype=torch.float64)
        for b in range(4):
            for a in range(mu.shape[-1]):
                m, s = mu[b, :, a].double(), log_std[b, :, a].double().exp()
                log_p = (wn[b].double()[:, None] * (-0.5 * ((grid[None] - m[:, None]) / s[:, None]) ** 2)).sum(0)
                p = torch.exp(log_p - log_p.max())
                p = p / p.sum()
                num_mean = (p * grid).sum()
                num_std = ((p * (grid - num_mean) ** 2).sum()).sqrt()
                assert float(num_mean) == pytest.approx(float(mean[b, a]), abs=1e-3)
                # the floor on the precision widens the composite by a factor below 1 + 1e-4 here
                assert float(num_std) == pytest.approx(float(comp_log_std[b, a].exp()), rel=2e-3)


def test_the_reference_transfer_starts_and_alternates_as_hatrl_transfer(engine_and_batch):
    engine = engine_and_batch[0]
    source = engine.policy.state_dict()
    cfg = dataclasses.replace(read_config(PRETRAINED), init_from=str(PRETRAINED), method_kwargs={})
    target, envs = build(cfg, n_envs=1, full_info=False)
    envs.close()
    fresh = {k: v.clone() for k, v in target.policy.state_dict().items()}
    method = get_method("hat", transfer=True)
    kw = method.resolve_kwargs({"keep_critic": True}, True)
    method.transfer_init(target.policy, source, kw)  # what hatrl transfer does at the start
    built, _ = build(cfg, n_envs=1, full_info=False)
    ref.start_transfer(built.policy, source, keep_critic=True)
    got, want = built.policy.state_dict(), target.policy.state_dict()
    assert got.keys() == want.keys()
    for k in want:
        torch.testing.assert_close(got[k], want[k], rtol=0, atol=0, msg=k)
        if k.startswith("gating."):  # the re-initialized phi: the fresh one, not the source's
            torch.testing.assert_close(got[k], fresh[k], rtol=0, atol=0, msg=k)
        else:
            torch.testing.assert_close(got[k], source[k], rtol=0, atol=0, msg=k)
    assert any(not torch.equal(fresh[k], source[k]) for k in fresh if k.startswith("gating."))

    groups = ["primitives", "gating", "critic"]
    for period, unit in ((5, "update"), (1, "update"), (3, "step"), (160, "step")):
        schedule = method.schedule({**kw, "period": period, "period_unit": unit}, True)
        for update in range(25):
            for step in range(0, 160, 7):
                assert schedule.trainable_step(update, step, 160, groups) == set(
                    ref.transfer_trains(update, step, period=period, unit=unit, steps_per_update=160))
