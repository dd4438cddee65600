"""benchmarks/method_cost.py: every method's engine builds at the standard scale's settings, one update is measured
in this thread's CPU time, and the summary takes each ratio to the flat policy per round and weighs MLSH's phases as
its pretraining schedule does."""

from __future__ import annotations

import pytest

from tests.conftest import script_module


@pytest.fixture(scope="module")
def mc():
    yield from script_module("benchmarks/method_cost.py")


def test_the_summary_takes_ratios_per_round_and_weighs_mlsh_phases(mc):
    res = {"gaussian": [[600.0, 400.0], [300.0, 200.0]],  # a slower, then a faster round: ratios stay per round
           "option-critic": [[1000.0, 1000.0], [500.0, 500.0]],
           "mlsh/warmup": [[800.0, 200.0], [400.0, 100.0]], "mlsh/joint": [[800.0, 1200.0], [400.0, 600.0]]}
    out = mc.summarize(res, (80, 120))
    assert out["option-critic"]["ratio"] == [2.0, 2.0]
    assert out["gaussian"]["ratio"] == [1.0, 1.0]
    run = out["mlsh (run)"]
    assert run["total"] == pytest.approx([(80 * 1000 + 120 * 2000) / 200, (80 * 500 + 120 * 1000) / 200])
    assert run["ratio"] == pytest.approx([1.6, 1.6])  # 1600 / 1000 and 800 / 500
    assert run["rollout"] == pytest.approx([800.0, 400.0])


def test_every_row_is_a_method_at_the_standard_settings_and_mlsh_is_measured_in_both_phases(mc):
    assert set(mc.rows()) == {"gaussian", "hat", "mcp", "option-critic", "mlsh/warmup", "mlsh/joint"}
    warmup, joint = mc._mlsh_updates()
    assert (warmup, joint) == (80, 120)  # the standard preset's MLSH schedule


@pytest.mark.parametrize("method", ["option-critic", "mlsh"])
def test_one_measured_update_runs_on_the_kernels_and_counts_its_env_steps(mc, method):
    from hatrl.threads import limit_threads

    limit_threads(1)
    engine, envs = mc.make_engine(method, seed=0)
    try:
        assert engine.kernels is not None and engine.kernels.has_grads  # the standard scale's numpy path
        idx = mc._mlsh_updates()[0] + 1 if method == "mlsh" else None  # MLSH: inside its joint phase
        if idx is not None:
            assert engine.schedule.phase(idx) == "joint"
        ro, up, n = mc.one_update(engine, update_idx=idx)
        assert n == 512 and ro > 0 and up > 0  # the standard scale's 512-step update, timed in CPU seconds
        assert engine.update_idx == (idx or 0) + 1
    finally:
        envs.close()


def test_a_variant_row_builds_its_method_with_its_policy_kwargs_over_the_presets(mc):
    assert set(mc.rows(variants=True)) - set(mc.rows()) == set(mc.VARIANTS)
    engine, envs = mc.make_engine("option-critic", seed=0, policy_kwargs=mc.VARIANTS["option-critic/term64x64"])
    try:
        pol = engine.policy
        assert [w.shape[-1] for w in pol.terminations.weights] == [64, 64, 1]
        assert pol.option_means.weights[0].shape[-1] == 256  # the preset's own sizes for the rest
        assert engine.kernels is not None and engine.kernels.has_grads
    finally:
        envs.close()


def test_settings_rows_are_every_method_at_other_settings_each_against_the_flat_policy_at_them(mc):
    got = mc.rows(settings=("env8",))
    assert set(got) == set(mc.rows()) | {f"{r} @env8" for r in mc.rows()}
    assert mc.split_row("mlsh/joint @env8") == ("mlsh/joint", "env8") and mc.split_row("hat") == ("hat", None)
    res = {"gaussian": [[600.0, 400.0]], "option-critic": [[1000.0, 1000.0]],
           "gaussian @env8": [[300.0, 100.0]], "option-critic @env8": [[600.0, 400.0]]}
    out = mc.summarize(res, (80, 120))
    assert out["option-critic"]["ratio"] == [2.0] and out["option-critic @env8"]["ratio"] == [2.5]
    engine, envs = mc.make_engine("mlsh", seed=0, settings="env8")
    try:
        assert envs.num_envs == 8 and engine.p.n_steps == 64 and engine.p.minibatch_size == 128
        from hatrl.presets import resolve

        assert engine.p.n_epochs == 5 and engine.p.lr == resolve(mc.SCALE, mc.TASK, "mlsh")["ppo"]["lr"]
        ro, up, n = mc.one_update(engine, update_idx=mc._mlsh_updates()[0] + 1)
        assert n == 512 and ro > 0 and up > 0  # the same 512 env steps per update, 8 x 64
    finally:
        envs.close()
