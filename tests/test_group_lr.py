"""``--group-lr``: a learning rate per parameter group, on both gradient paths, annealed and frozen correctly."""

from __future__ import annotations

import pytest
import torch

from hatrl.errors import ConfigError
from hatrl.kernels.optim import adam_step, fast_adam_ok
from hatrl.train import build
from tests.conftest import tiny_config

ANT = "hatrl/AntContinuousGoal-v0"
SMALL_MCP = {"primitive_trunk": [16], "gating_hidden": [16], "critic_hidden": [16], "n_primitives": 3}


def _run(group_lr, kernels="numpy", updates=2, anneal=False, method="mcp"):
    cfg = tiny_config(ANT, method=method, total_steps=64 * 4, policy_kwargs=SMALL_MCP,
                      ppo={"kernels": kernels, "group_lr": group_lr, "anneal_lr": anneal})
    engine, envs = build(cfg)
    engine.reset(0)
    start = {n: p.detach().clone() for n, p in engine.policy.named_parameters()}
    rows = [engine.iterate() for _ in range(updates)]
    envs.close()
    return engine, start, rows


def _group_of(engine):
    return {id(q): g for g, ps in engine.groups.items() for q in ps}


def test_a_group_named_with_the_common_lr_is_bit_identical_to_none():
    a, _, _ = _run({})
    b, _, _ = _run({"gating": 3e-4, "critic": 3e-4})  # tiny_config's lr is the default 3e-4
    assert len(b.optimizer.param_groups) == 1
    for (n, p), q in zip(a.policy.named_parameters(), b.policy.parameters(), strict=True):
        assert torch.equal(p, q), n


@pytest.mark.parametrize("kernels", ["numpy", "torch"])
def test_group_lr_steps_each_group_at_its_own_rate_as_torch_adam_with_param_groups(kernels):
    """The engine's step (the direct fused kernel per param group) against torch's own Adam with the same
    param groups, on the same gradients: bit-identical; the named group's first step is lr-sized."""
    eng, start, _ = _run({"gating": 1e-2}, kernels=kernels, updates=1)
    assert sorted(pg["lr"] for pg in eng.optimizer.param_groups) == [3e-4, 1e-2]
    group = _group_of(eng)
    # Adam's first step moves each coordinate by ~lr (sign of the gradient): the gating's by 1e-2, others 3e-4.
    steps = {g: 0.0 for g in eng.groups}
    for n, p in eng.policy.named_parameters():
        steps[group[id(p)]] = max(steps[group[id(p)]], float((p.detach() - start[n]).abs().max()))
    assert steps["gating"] > 10 * max(steps["primitives"], steps["critic"])

    # The direct kernel over two param groups against opt.step() over the same groups.
    def make():
        torch.manual_seed(0)
        return [torch.nn.Parameter(torch.randn(4, 3)), torch.nn.Parameter(torch.randn(3))]

    ref, fast = make(), make()
    o_ref = torch.optim.Adam([{"params": ref[:1], "lr": 1e-2}, {"params": ref[1:], "lr": 1e-3}], fused=True)
    o_fast = torch.optim.Adam([{"params": fast[:1], "lr": 1e-2}, {"params": fast[1:], "lr": 1e-3}], fused=True)
    assert fast_adam_ok(o_fast)
    for step in range(4):
        for ps, opt, direct in ((ref, o_ref, False), (fast, o_fast, True)):
            for q in ps:
                q.grad = None
            loss = (ps[0].sum(0) * ps[1]).pow(2).sum()
            loss.backward()
            if step == 2:  # a frozen parameter (no gradient) is skipped in its group
                ps[1].grad = None
            adam_step(opt, ps, fast=True) if direct else opt.step()
        for a, b in zip(ref, fast, strict=True):
            assert torch.equal(a, b)


def test_group_lr_anneals_every_group_alike():
    eng, _, rows = _run({"gating": 1e-2}, anneal=True, updates=2)
    frac = 1 - 2 / 4  # after 2 of 4 updates, the rate set for the third
    eng._anneal_lr()
    lrs = sorted(pg["lr"] for pg in eng.optimizer.param_groups)
    assert lrs == pytest.approx([3e-4 * frac, 1e-2 * frac])
    assert rows[1]["train/lr"] == pytest.approx(3e-4 * (1 - 1 / 4))  # the logged rate is --lr's


def test_a_frozen_group_with_its_own_lr_stays_bit_identical():
    from hatrl.algos.schedules import Fixed

    cfg = tiny_config(ANT, method="mcp", total_steps=64 * 4, policy_kwargs=SMALL_MCP,
                      ppo={"group_lr": {"gating": 1e-2, "primitives": 1e-3}})
    engine, envs = build(cfg)
    engine.reset(0)
    engine.iterate()  # every group holds Adam moments now
    engine.schedule = Fixed(("primitives", "critic"))
    before = {n: p.detach().clone() for n, p in engine.policy.named_parameters()}
    engine.iterate()
    envs.close()
    group = _group_of(engine)
    for n, p in engine.policy.named_parameters():
        if group[id(p)] == "gating":
            assert torch.equal(p, before[n]), f"frozen {n} moved"


def test_group_lr_refuses_unknown_groups_and_bad_rates():
    with pytest.raises(ConfigError, match=r"lacks; its parameter groups are \['critic', 'gating', 'primitives'\]"):
        _run({"gate": 1e-3}, updates=0)
    for bad in ({"gating": 0}, {"gating": -1e-3}, {"gating": True}, {"gating": "1e-3"}, {"": 1e-3},
                {"gating": float("nan")}):
        with pytest.raises(ConfigError, match="--group-lr takes"):
            tiny_config(ppo={"group_lr": bad})
