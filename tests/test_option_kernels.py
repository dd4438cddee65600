"""The option-critic and MLSH fast paths (hatrl.kernels.option_critic, hatrl.kernels.mlsh) against the plain one:
the numpy grouped-rows network against BatchedMLP.forward_rows and autograd, inference (the same draws, the same
option and master steps), the closed-form loss gradients against autograd of the policies' losses, and two engine
updates on both paths."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from hatrl.kernels import kernels_for
from hatrl.kernels.mlsh import MLSHKernels
from hatrl.kernels.nets import NumpyBatchedRows
from hatrl.kernels.option_critic import OptionCriticKernels
from hatrl.policies.mlsh import MLSHPolicy
from hatrl.policies.networks import BatchedMLP
from hatrl.policies.option_critic import OptionCriticPolicy
from tests.test_fast_paths import _assert_agree, _compare_grads, _updated

OBS = gym.spaces.Dict({"state": gym.spaces.Box(-np.inf, np.inf, (5,)), "goal": gym.spaces.Box(-np.inf, np.inf, (2,))})
ACT = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
INDEX = {"one-row": [2], "one-member": [1, 1, 1, 1, 1], "all-members": [0, 3, 1, 3, 0, 2, 3, 1, 1],
         "two-members": [3, 0, 0, 3, 3, 0]}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.mark.parametrize("fused", [False, True])
@pytest.mark.parametrize("activation", ["relu", "tanh", "elu"])
@pytest.mark.parametrize("case", list(INDEX))
def test_numpy_batched_rows_forward_and_backward_match_torch(fused: bool, activation: str, case: str) -> None:
    torch.manual_seed(0)
    net = BatchedMLP(4, 5, (7, 6), 3, activation, out_gain=0.5, fused_first_layer=fused)
    with torch.no_grad():
        for b in net.biases:
            b.normal_()
    idx = torch.tensor(INDEX[case])
    x = torch.randn(len(idx), 5)
    g_out = torch.randn(len(idx), 3)
    ref = net.forward_rows(x, idx)
    (ref * g_out).sum().backward()
    rows = NumpyBatchedRows(net)
    out, kept = rows.forward_keep(x.numpy(), idx.numpy())
    np.testing.assert_allclose(out, ref.detach().numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(rows.forward(x.numpy(), idx.numpy()), out, rtol=0, atol=0)
    grads = {q: np.full(q.shape, np.nan, np.float32) for q in net.parameters()}
    rows.backward(kept, g_out.numpy(), grads)
    for q in net.parameters():
        np.testing.assert_allclose(grads[q], q.grad.numpy(), rtol=1e-4, atol=1e-6)


def _policy(**kw) -> OptionCriticPolicy:
    torch.manual_seed(0)
    pol = OptionCriticPolicy(OBS, ACT, hidden=(16, 16), **kw)
    with torch.no_grad():  # as after training: options apart, terminations and choices not uniform
        for q in pol.parameters():
            q.add_(0.3 * torch.randn_like(q))
    return pol


def _obs(n: int, seed: int = 1) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {k: torch.randn(n, *v.shape, generator=g) for k, v in OBS.spaces.items()}


STATES = {"fresh": [-1, -1, -1, -1, -1, -1], "running": [0, 3, 2, 2, 1, 0], "mixed": [-1, 2, 0, -1, 3, 3],
          "batch-of-one": [2], "batch-of-one-fresh": [-1]}


@pytest.mark.parametrize("state", list(STATES))
@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_act_and_value_kernels_equal_the_torch_path_with_the_same_draws(state: str, activation: str) -> None:
    pol = _policy(activation=activation)
    kern = kernels_for(pol, "numpy")
    assert isinstance(kern, OptionCriticKernels) and kern.has_grads
    prev = torch.tensor(STATES[state])
    obs = _obs(len(prev))
    np_obs = {k: v.numpy() for k, v in obs.items()}
    for det in (False, True):
        torch.manual_seed(9)
        with torch.no_grad():
            ref = pol.act(obs, {"option": prev}, deterministic=det)
            ref_value = pol.value(obs, {"option": prev})
        rng_after = torch.get_rng_state()
        torch.manual_seed(9)
        got = kern.act(np_obs, {"option": prev}, deterministic=det)
        assert torch.equal(torch.get_rng_state(), rng_after), "the kernels drew other noise"
        assert got.extras.keys() == ref.extras.keys() and got.state.keys() == ref.state.keys()
        for k in ("option", "option_start", "terminate"):
            assert got.extras[k].dtype == ref.extras[k].dtype and torch.equal(got.extras[k], ref.extras[k]), k
        assert torch.equal(got.state["option"], ref.state["option"])
        for a, b in [(got.actions, ref.actions), (got.log_prob, ref.log_prob), (got.value, ref.value),
                     (torch.from_numpy(kern.value(np_obs, {"option": prev})), ref_value),
                     *((got.extras[k], ref.extras[k]) for k in ("beta_prev", "omega_log_prob", "v_omega",
                                                                 "termination_advantage"))]:
            assert a.dtype == torch.float32 and a.shape == b.shape
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)


def _extras(pol: OptionCriticPolicy, obs, n: int, seed: int = 3, prev: torch.Tensor | None = None
            ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """A minibatch as the engine stores it: actions and extras from acting, an omega advantage, the states."""
    g = torch.Generator().manual_seed(seed)
    prev = torch.randint(-1, pol.k, (n,), generator=g) if prev is None else prev
    with torch.no_grad():
        step = pol.act(obs, {"option": prev})
    ex = {k: v.clone() for k, v in step.extras.items()}
    ex["state/option"] = prev
    ex["omega_advantage"] = torch.randn(n, generator=g)
    ex["omega_log_prob"] = ex["omega_log_prob"] + 0.2 * torch.randn(n, generator=g)  # ratios off 1: some clipped
    return step.actions, ex


ALL_GROUPS = ("options", "terminations", "policy_over_options", "critic")
BATCHES = {  # (minibatch size, the options running before each row: None random, -1 an episode start)
    "mixed": (24, None), "no-option-start": (12, [0, 1, 2, 3] * 3), "all-episode-starts": (9, [-1] * 9),
    "batch-of-one": (1, [2]), "batch-of-one-start": (1, [-1]), "one-option": (8, [3] * 8)}


LOSS_CASES = [(t, c, "mixed") for t in (ALL_GROUPS, ("options", "critic"), ("terminations",), ("policy_over_options",))
              for c in (False, True)] + [(ALL_GROUPS, False, b) for b in BATCHES if b != "mixed"]


@pytest.mark.parametrize("trainable, clip_vloss, batch", LOSS_CASES)
def test_loss_grads_match_autograd(trainable: tuple, clip_vloss: bool, batch: str) -> None:
    pol = _policy(deliberation_cost=0.05, option_entropy=0.03, termination_coef=0.7)
    kern = kernels_for(pol, "numpy")
    n, prev = BATCHES[batch]
    obs = _obs(n)
    actions, ex = _extras(pol, obs, n, prev=None if prev is None else torch.tensor(prev))
    if batch == "no-option-start":  # every row keeps its running option (no termination fired)
        ex["option"], ex["option_start"] = ex["state/option"].clone(), torch.zeros(n, dtype=torch.bool)
    kw = dict(clip_coef=0.2, clip_vloss=clip_vloss, vf_coef=0.5, ent_coef=0.01, norm_adv=True)
    _compare_grads(pol, kern, obs, actions, trainable, kw, extras=ex)


@pytest.mark.parametrize("change", ["add_", "load_state_dict", "assign", "reset_group", "double-float"])
def test_the_kernels_follow_every_change_of_the_parameters(change: str) -> None:
    """Acting after an in-place update, a load (in place or by assignment), a re-initialized group or a round trip
    through another dtype computes with the new parameters, as the torch path does."""
    for make in (_policy, _mlsh):
        pol = make()
        kern = kernels_for(pol, "numpy")
        state = ({"option": torch.tensor([1, -1, 3])} if isinstance(pol, OptionCriticPolicy)
                 else {"sub": torch.tensor([1, 0, 2]), "counter": torch.tensor([0, 4, 9])})
        obs = _obs(3)
        np_obs = {k: v.numpy() for k, v in obs.items()}
        kern.act(np_obs, state, deterministic=True)  # the caches built
        other = make()
        with torch.no_grad():
            for q in other.parameters():
                q.add_(torch.randn_like(q))
        if change == "add_":
            with torch.no_grad():
                for q in pol.parameters():
                    q.add_(torch.randn_like(q))
        elif change == "load_state_dict":
            pol.load_state_dict(other.state_dict())
        elif change == "assign":
            pol.load_state_dict(other.state_dict(), assign=True)
        elif change == "reset_group":
            for group in pol.parameter_groups():
                pol.reset_group(group)
        else:
            pol.double().float()
        with torch.no_grad():
            ref = pol.act(obs, state, deterministic=True)
        got = kern.act(np_obs, state, deterministic=True)
        torch.testing.assert_close(got.actions, ref.actions, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(got.value, ref.value, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(torch.from_numpy(kern.value(np_obs, state)), pol.value(obs, state).detach(),
                                   rtol=1e-5, atol=1e-5)


def test_a_subclass_that_changes_a_method_keeps_the_plain_path() -> None:
    class Other(OptionCriticPolicy):
        def auxiliary_loss(self, obs, ev):
            return ev.value.mean(), {}

    torch.manual_seed(0)
    assert kernels_for(Other(OBS, ACT), "numpy") is None
    assert kernels_for(_policy(), "torch") is None
    assert not kernels_for(_policy(), "numpy-flat").has_grads  # numpy inference, autograd's gradient


def test_engine_option_critic_kernels_and_torch_agree() -> None:
    """Two updates on each path: parameters, Adam moments and logged metrics agree to float32 rounding (the same
    shuffles and noise drawn, the same options run)."""
    kw = dict(task="hatrl_test/DictCounter-v0", method="option-critic", policy_kwargs={"hidden": [16, 16]})
    a, ma = _updated("numpy", **kw)
    b, mb = _updated("torch", **kw)
    _assert_agree(a, ma, b, mb)
    for x, y in zip(ma, mb, strict=True):
        for k in ("oc/termination_loss", "oc/omega_policy_loss", "oc/beta_mean"):
            assert x[k] == pytest.approx(y[k], rel=1e-3, abs=1e-6), k


def test_smaller_termination_networks_keep_the_kernels_equal_to_the_torch_path() -> None:
    """``termination_hidden`` (the terminations' own sizes): acting and the loss's gradients as autograd's."""
    pol = _policy(termination_hidden=(8,))
    assert [lin.shape[-1] for lin in pol.terminations.weights] == [8, 1]
    assert pol.option_means.weights[0].shape[-1] == 16
    kern = kernels_for(pol, "numpy")
    prev = torch.tensor(STATES["mixed"])
    obs = _obs(len(prev))
    torch.manual_seed(9)
    with torch.no_grad():
        ref = pol.act(obs, {"option": prev})
    torch.manual_seed(9)
    got = kern.act({k: v.numpy() for k, v in obs.items()}, {"option": prev})
    assert torch.equal(got.extras["option"], ref.extras["option"])
    torch.testing.assert_close(got.extras["beta_prev"], ref.extras["beta_prev"], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(got.actions, ref.actions, rtol=1e-5, atol=1e-5)
    obs = _obs(24)
    actions, ex = _extras(pol, obs, 24)
    _compare_grads(pol, kern, obs, actions, ALL_GROUPS,
                   dict(clip_coef=0.2, clip_vloss=False, vf_coef=0.5, ent_coef=0.01, norm_adv=True), extras=ex)
    for bad in ((), (0,), (8.5,), "64"):
        with pytest.raises(ValueError, match="termination_hidden"):
            OptionCriticPolicy(OBS, ACT, hidden=(16, 16), termination_hidden=bad)


# ------------------------------------------------------------------ MLSH


def _mlsh(**kw) -> MLSHPolicy:
    torch.manual_seed(0)
    pol = MLSHPolicy(OBS, ACT, hidden=(16, 16), macro_duration=3, **kw)
    with torch.no_grad():
        for q in pol.parameters():
            q.add_(0.3 * torch.randn_like(q))
    return pol


MLSH_STATES = {"master-acts": ([0, 3, 6, 0], [1, 2, 0, 3]), "none-acts": ([1, 2, 4, 5], [0, 3, 3, 1]),
               "mixed": ([0, 1, 3, 5, 9], [2, 2, 0, 1, 3]), "batch-of-one": ([6], [1]), "batch-of-one-runs": ([7], [2])}


@pytest.mark.parametrize("state", list(MLSH_STATES))
def test_mlsh_act_and_value_kernels_equal_the_torch_path_with_the_same_draws(state: str) -> None:
    pol = _mlsh()
    kern = kernels_for(pol, "numpy")
    assert isinstance(kern, MLSHKernels) and kern.has_grads
    counter, sub = (torch.tensor(v) for v in MLSH_STATES[state])
    st = {"sub": sub, "counter": counter}
    obs = _obs(len(sub))
    np_obs = {k: v.numpy() for k, v in obs.items()}
    for det in (False, True):
        torch.manual_seed(9)
        with torch.no_grad():
            ref = pol.act(obs, st, deterministic=det)
            ref_value = pol.value(obs, st)
        rng_after = torch.get_rng_state()
        torch.manual_seed(9)
        got = kern.act(np_obs, st, deterministic=det)
        assert torch.equal(torch.get_rng_state(), rng_after), "the kernels drew other noise"
        assert got.extras.keys() == ref.extras.keys() and got.state.keys() == ref.state.keys()
        for k in ("sub", "master_acted"):
            assert got.extras[k].dtype == ref.extras[k].dtype and torch.equal(got.extras[k], ref.extras[k]), k
        for k in ("sub", "counter"):
            assert torch.equal(got.state[k], ref.state[k]), k
        for a, b in [(got.actions, ref.actions), (got.log_prob, ref.log_prob), (got.value, ref.value),
                     (torch.from_numpy(kern.value(np_obs, st)), ref_value),
                     (got.extras["master_log_prob"], ref.extras["master_log_prob"]),
                     (got.extras["master_value"], ref.extras["master_value"])]:
            assert a.dtype == torch.float32 and a.shape == b.shape
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("trainable", [("master", "subpolicies", "critic"), ("master", "critic"), ("subpolicies",)])
@pytest.mark.parametrize("decisions", [0, 1, 7])
def test_mlsh_loss_grads_match_autograd(trainable: tuple, decisions: int) -> None:
    pol = _mlsh(master_entropy=0.05, master_vf_coef=0.7, master_clip=0.15)
    kern = kernels_for(pol, "numpy")
    n = 20
    obs = _obs(n)
    g = torch.Generator().manual_seed(3)
    st = {"sub": torch.randint(0, pol.k, (n,), generator=g), "counter": torch.randint(0, 12, (n,), generator=g)}
    with torch.no_grad():
        step = pol.act(obs, st)
    mask = torch.zeros(n, dtype=torch.bool)
    mask[torch.randperm(n, generator=g)[:decisions]] = True
    ex = {**{k: v.clone() for k, v in step.extras.items()}, "state/counter": st["counter"],
          "master_log_prob": step.extras["master_log_prob"] - 1.0 + 0.3 * torch.randn(n, generator=g),
          "master_advantage": torch.randn(n, generator=g), "master_return": torch.randn(n, generator=g),
          "master_mask": mask}
    kw = dict(clip_coef=0.2, clip_vloss=True, vf_coef=0.5, ent_coef=0.01, norm_adv=True)
    _compare_grads(pol, kern, obs, step.actions, trainable, kw, extras=ex)


def test_engine_mlsh_kernels_and_torch_agree() -> None:
    kw = dict(task="hatrl_test/DictCounter-v0", method="mlsh",
              policy_kwargs={"hidden": [16, 16], "macro_duration": 2},
              method_kwargs={"warmup_updates": 1, "joint_updates": 1})
    a, ma = _updated("numpy", **kw)
    b, mb = _updated("torch", **kw)
    _assert_agree(a, ma, b, mb)
    for x, y in zip(ma, mb, strict=True):
        for k in ("mlsh/master_policy_loss", "mlsh/master_value_loss", "mlsh/master_entropy"):
            assert x[k] == pytest.approx(y[k], rel=1e-3, abs=1e-6), k
