"""HAT/MCP through the engine: pretraining, transfer initialization, alternation, frozen-means-frozen."""

from __future__ import annotations

import csv
import re
import shutil

import pytest
import torch

from hatrl.algos.ppo import PPO
from hatrl.cli import main
from hatrl.config import TrainConfig
from hatrl.errors import RunDirError
from hatrl.runs import load_checkpoint, read_config
from hatrl.train import train
from tests.conftest import tiny_config

SMALL = {"primitive_trunk": [16], "primitive_branch": [8], "gating_state_hidden": [8], "gating_goal_hidden": [8],
         "gating_hidden": [8], "critic_hidden": [8], "n_primitives": 4}


@pytest.fixture(scope="module")
def hat_source(tmp_path_factory):
    d = tmp_path_factory.mktemp("hat") / "pre"
    cfg = tiny_config("hatrl_test/DictCounter-v0", method="hat", policy_kwargs=SMALL, total_steps=64 * 2,
                      method_kwargs={"alpha": 0.05, "beta": 0.05})
    train(cfg, d, progress=False)
    return d


def _transfer(source, out, method="hat", updates=4, **mk):
    base = tiny_config("hatrl_test/DictCounter-v0", method=method, policy_kwargs=SMALL, init_from=str(source),
                       total_steps=64 * updates, seed=3, method_kwargs=mk)
    return TrainConfig(**{**base.to_dict(), "ppo": base.ppo})


def _watch(monkeypatch):
    """Record the policy's parameters before every update and the phase it trained."""
    snaps = []
    orig = PPO.iterate

    def spy(self):
        before = {n: p.detach().clone() for n, p in self.policy.named_parameters()}
        row = orig(self)
        snaps.append((row["train/phase"], before, {n: p.detach().clone() for n, p in self.policy.named_parameters()}))
        return row

    monkeypatch.setattr(PPO, "iterate", spy)
    return snaps


def test_pretraining_logs_hat_diagnostics(hat_source):
    header = (hat_source / "progress.csv").read_text().splitlines()[0].split(",")
    for col in ["hat/pairwise_kl", "hat/ur", "hat/weight_0", "hat/weight_3", "hat/weight_entropy", "phase"]:
        assert col in header, col


def test_hat_transfer_loads_primitives_reinitializes_gating_and_alternates(hat_source, tmp_path, monkeypatch):
    src = load_checkpoint(hat_source)["engine"]
    snaps = _watch(monkeypatch)
    out = train(_transfer(hat_source, tmp_path / "t", period=1), tmp_path / "t", progress=False)
    phases = [s[0] for s in snaps]
    assert phases == ["gating", "primitives", "gating", "primitives"]
    start = snaps[0][1]
    for k, v in src["policy"].items():
        if k.startswith("primitives."):
            assert torch.equal(start[k], v), f"{k} not loaded"
        elif k.startswith("gating."):
            assert not torch.equal(start[k], v), f"{k} not re-initialized"
    for phase, before, after in snaps:
        frozen = "primitives." if phase == "gating" else "gating."
        trained = "gating." if phase == "gating" else "primitives."
        for k in before:
            if k.startswith(frozen):
                assert torch.equal(before[k], after[k]), f"{k} moved while frozen ({phase} phase)"
        assert any(not torch.equal(before[k], after[k]) for k in before if k.startswith(trained))
        assert any(not torch.equal(before[k], after[k]) for k in before if k.startswith("critic."))
    # the state normalizer comes from the source run and stays frozen (a frozen group reads it in every phase);
    # the goal's restarts and adapts while only the primitives are frozen (the first reset and the gating phases)
    end = load_checkpoint(out)["engine"]["obs_norm"]
    assert end["goal"]["count"] == pytest.approx(1 + 64 * 2, abs=1e-3)
    assert end["state"]["count"] == src["obs_norm"]["state"]["count"]


def test_mcp_transfer_never_moves_primitives(hat_source, tmp_path, monkeypatch):
    src = load_checkpoint(hat_source)["engine"]["policy"]
    snaps = _watch(monkeypatch)
    train(_transfer(hat_source, tmp_path / "m", method="mcp", updates=3), tmp_path / "m", progress=False)
    end = load_checkpoint(tmp_path / "m")["engine"]["policy"]
    for k, v in src.items():
        if k.startswith("primitives."):
            assert torch.equal(end[k], v), k
    assert all(s[0] == "gating+critic" for s in snaps)


def test_transfer_regularizers_are_off(hat_source, tmp_path):
    train(_transfer(hat_source, tmp_path / "t", period=2, updates=3), tmp_path / "t", progress=False)
    rows = (tmp_path / "t" / "progress.csv").read_text().splitlines()
    header = rows[0].split(",")
    for r in rows[1:]:
        vals = dict(zip(header, r.split(","), strict=True))
        assert float(vals["hat/dr_loss"]) == 0.0 and float(vals["hat/ur_loss"]) == 0.0


def test_transfer_errors(hat_source, tmp_path, capsys):
    def run(*args):
        code = main([str(a) for a in args])
        return code, capsys.readouterr().err

    common = ["--steps", 128, "--n-steps", 64, "--minibatch-size", 32, "--quiet"]
    code, err = run("transfer", "--from", hat_source, "--task", "InvertedPendulum-v5", "--method", "hat",
                    "--out", tmp_path / "a", *common)
    assert code == 2 and "state size" in err, err
    code, err = run("transfer", "--from", hat_source, "--task", "hatrl_test/DictCounter-v0", "--method", "hat",
                    "--period", 0, "--out", tmp_path / "b", *common)
    assert code == 2 and "period must be a positive integer" in err, err
    for period in (2, 10**9):  # the run's 2 updates: all gating, no primitives phase; nothing written
        code, err = run("transfer", "--from", hat_source, "--task", "hatrl_test/DictCounter-v0", "--method", "hat",
                        "--period", period, "--out", tmp_path / "p", *common)
        assert code == 2 and f"--period {period} is not shorter than the run: its 2 updates" in err, err
        assert "give --period below 2" in err and not (tmp_path / "p").exists()
    steps = ["--method-kwargs", '{"period_unit": "step"}']  # counted in gradient steps, 2 updates hold many
    code, err = run("transfer", "--from", hat_source, "--task", "hatrl_test/DictCounter-v0", "--method", "hat",
                    "--period", 10**6, *steps, "--out", tmp_path / "s", *common)
    assert code == 2 and "--period 1000000 (gradient steps) is not shorter than the run: its " in err, err
    code, err = run("transfer", "--from", hat_source, "--task", "hatrl_test/DictCounter-v0", "--method", "hat",
                    "--period", 3, *steps, "--out", tmp_path / "s", *common)
    assert code == 0, err
    code, err = run("transfer", "--from", hat_source, "--task", "hatrl_test/DictCounter-v0", "--method", "hat",
                    "--method-kwargs", '{"alpha": 0.1}', "--out", tmp_path / "c", *common)
    accepted = "['gating_start', 'keep_critic', 'keep_gating', 'keep_goal_norm', 'period', 'period_unit']"
    assert code == 2 and f"accepts {accepted}" in err, err
    code, err = run("transfer", "--from", hat_source, "--task", "hatrl_test/DictCounter-v0", "--method", "hat",
                    "--policy-kwargs", '{"n_primitives": 3}', "--out", tmp_path / "d", *common)
    assert code == 2 and "primitives" in err, err
    code, err = run("transfer", "--from", hat_source, "--task", "hatrl_test/DictCounter-v0", "--method",
                    "finetune", "--out", tmp_path / "e", *common)
    assert code == 2 and "transfers from runs of gaussian" in err, err
    for name in "abcde":
        assert not (tmp_path / name).exists()


def test_keep_critic_loads_the_critic(hat_source, tmp_path, monkeypatch):
    src = load_checkpoint(hat_source)["engine"]["policy"]
    snaps = _watch(monkeypatch)
    train(_transfer(hat_source, tmp_path / "k", updates=1, keep_critic=True), tmp_path / "k", progress=False)
    for k, v in src.items():
        if k.startswith("critic."):
            assert torch.equal(snaps[0][1][k], v), k


@pytest.mark.parametrize("method", ["hat", "mcp"])
def test_keep_gating_loads_the_gating_and_the_default_reinitializes_it(hat_source, tmp_path, monkeypatch, method):
    src = load_checkpoint(hat_source)["engine"]["policy"]
    gating = [k for k in src if k.startswith("gating.")]
    assert gating
    snaps = _watch(monkeypatch)
    train(_transfer(hat_source, tmp_path / "k", method=method, updates=1, keep_gating=True, keep_goal_norm=True),
          tmp_path / "k", progress=False)
    train(_transfer(hat_source, tmp_path / "f", method=method, updates=1), tmp_path / "f", progress=False)
    kept, fresh = snaps[0][1], snaps[1][1]
    assert all(torch.equal(kept[k], src[k]) for k in gating)
    assert not all(torch.equal(fresh[k], src[k]) for k in gating)
    assert read_config(tmp_path / "f").method_kwargs["keep_gating"] is False  # recorded, as every kwarg


@pytest.mark.parametrize("method", ["hat", "mcp"])
def test_gating_start_source_blend_starts_the_fresh_gates_at_the_sources_logged_average(
        hat_source, tmp_path, monkeypatch, method):
    from hatrl.methods.hat import source_gate_blend

    blend = source_gate_blend(hat_source)
    rows = [r for r in csv.DictReader((hat_source / "progress.csv").open())][-20:]
    assert blend == pytest.approx([sum(float(r[f"hat/weight_{i}"]) for r in rows) / len(rows) for i in range(4)])
    snaps = _watch(monkeypatch)
    train(_transfer(hat_source, tmp_path / "b", method=method, updates=1, gating_start="source-blend"),
          tmp_path / "b", progress=False)
    train(_transfer(hat_source, tmp_path / "u", method=method, updates=1), tmp_path / "u", progress=False)
    key = max((k for k in snaps[0][1] if re.fullmatch(r"gating\.head\.layers\.\d+\.bias", k)),
              key=lambda k: int(k.split(".")[3]))
    w = torch.tensor(blend, dtype=torch.float64)
    torch.testing.assert_close(snaps[0][1][key], torch.log(w / (1 - w)).float())  # before the first update
    assert torch.count_nonzero(snaps[1][1][key]) == 0  # uniform: every gate at sigmoid(0) = 1/2
    others = [k for k in snaps[0][1] if k.startswith("gating.") and k != key]
    assert all(torch.equal(snaps[0][1][k], snaps[1][1][k]) for k in others)  # the same fresh phi otherwise
    assert read_config(tmp_path / "b").method_kwargs["gating_start"] == "source-blend"


def test_gating_start_errors(hat_source, tmp_path, capsys):
    def run(*args):
        code = main([str(a) for a in args])
        return code, capsys.readouterr().err

    common = ["--task", "hatrl_test/DictCounter-v0", "--method", "hat", "--steps", 64, "--n-steps", 64,
              "--minibatch-size", 32, "--n-epochs", 1, "--quiet"]
    code, err = run("transfer", "--from", hat_source, "--method-kwargs", '{"gating_start": "mean"}',
                    "--out", tmp_path / "a", *common)
    assert code == 2 and "gating_start must be one of 'uniform', 'source-blend', got 'mean'" in err, err
    code, err = run("transfer", "--from", hat_source, "--method-kwargs",
                    '{"gating_start": "source-blend", "keep_gating": true, "keep_goal_norm": true}',
                    "--out", tmp_path / "b", *common)
    assert code == 2 and "keep_gating keeps the source's: give one of them" in err, err
    bare = tmp_path / "bare"  # a source run whose progress.csv logs no gate weights
    shutil.copytree(hat_source, bare)
    (bare / "progress.csv").write_text("update,env_steps\n1,64\n")
    code, err = run("transfer", "--from", bare, "--method-kwargs", '{"gating_start": "source-blend"}',
                    "--out", tmp_path / "c", *common)
    assert code == 2 and "logs none (hat/weight_i)" in err and "gating_start='uniform'" in err, err
    assert not any((tmp_path / d).exists() for d in ("a", "b", "c"))


def test_the_api_and_the_cli_set_up_a_transfer_alike(hat_source, tmp_path, capsys):
    """Given no policy kwargs, ``train()`` and ``hatrl transfer`` both build the source run's networks (the kept
    primitives need them), record them, and train the same numbers; a later resume through either agrees."""
    from dataclasses import replace

    cfg = replace(_transfer(hat_source, tmp_path / "api", updates=2), policy_kwargs={})
    api = train(cfg, tmp_path / "api", progress=False)
    code = main([str(a) for a in ("transfer", "--from", hat_source, "--task", "hatrl_test/DictCounter-v0",
                                  "--method", "hat", "--out", tmp_path / "cli", "--steps", 128, "--n-steps", 64,
                                  "--n-epochs", 2, "--minibatch-size", 32, "--seed", 3, "--checkpoint-every", 1,
                                  "--tensorboard", "false", "--quiet")])
    assert code == 0, capsys.readouterr().err
    configs = [read_config(d) for d in (api, tmp_path / "cli")]
    assert configs[0].policy_kwargs == configs[1].policy_kwargs == SMALL
    # the CLI records which preset it filled the unset values from (here the source's PPO; a stock task's preset)
    assert configs[0].preset is None and configs[1].preset == "sb3-defaults"
    assert configs[0].to_dict() == {**configs[1].to_dict(), "init_from": configs[0].init_from, "preset": None}
    a, b = (load_checkpoint(d)["engine"]["policy"] for d in (api, tmp_path / "cli"))
    assert all(torch.equal(a[k], b[k]) for k in a)
    train(cfg, api, resume=True, progress=False)  # the same config: already complete, nothing to refuse
    with pytest.raises(RunDirError, match="differs") as err:  # only the real difference is named
        train(replace(cfg, seed=cfg.seed + 1), api, resume=True, progress=False)
    assert "seed: 3" in str(err.value) and "policy_kwargs" not in str(err.value)
    train(replace(cfg, total_steps=64 * 3), api, resume=True, progress=False)  # the kwargs resolve as they did
    assert load_checkpoint(api)["engine"]["counters"]["update_idx"] == 3


def test_transfer_policy_kwargs_given_are_kept(hat_source, tmp_path):
    """Given policy kwargs are the transfer's own (here the same sizes, and another gating initialization)."""
    from hatrl.transfer import transfer_config

    cfg = _transfer(hat_source, tmp_path / "g")
    assert transfer_config(cfg) is cfg
    from dataclasses import replace

    assert transfer_config(replace(cfg, policy_kwargs={})).policy_kwargs == SMALL
    scratch = tiny_config("hatrl_test/DictCounter-v0", method="hat")
    assert transfer_config(scratch) is scratch


def test_alternating_in_gradient_steps_schedule():
    from hatrl.algos.schedules import Alternating

    s = Alternating(period=3, phases=(("gating", "critic"), ("primitives", "critic")), unit="step")
    groups = ["primitives", "gating", "critic"]
    seq = [s.trainable_step(u, j, 4, groups) for u in range(2) for j in range(4)]  # 8 steps, runs across updates
    g, p = {"gating", "critic"}, {"primitives", "critic"}
    assert seq == [g, g, g, p, p, p, g, g]
    assert s.trainable(0, groups) == {"gating", "primitives", "critic"} and s.phase(0) == "steps"
    assert s.update_phases(0, 4, groups) == [g, p] and s.update_phases(0, 2, groups) == [g]
    per_update = Alternating(period=2, phases=(("gating", "critic"), ("primitives", "critic")))
    assert [per_update.trainable_step(u, 5, 10, groups) for u in range(4)] == [g, g, p, p]
    with pytest.raises(ValueError, match="unit must be"):
        Alternating(period=1, phases=(("gating",),), unit="epoch")


@pytest.mark.parametrize("kernels", ["numpy", "torch"])
def test_hat_alternating_in_gradient_steps_trains_one_group_per_step(hat_source, tmp_path, monkeypatch, kernels):
    """period_unit "step": each minibatch step moves its phase's groups only (bit for bit), the phases switching
    inside an update and running on across updates; the state statistics stay fixed and the goal's adapt."""
    from dataclasses import replace

    import hatrl.algos.ppo as ppo_mod

    stepped: list[set[str]] = []
    orig = ppo_mod.adam_step

    def spy(opt, params, fast):
        self_groups = spy.groups
        ids = {id(q) for q in params if q.grad is not None}
        stepped.append({g for g, ps in self_groups.items() if any(id(q) in ids for q in ps)})
        return orig(opt, params, fast)

    orig_init = PPO.__init__

    def init(self, *a, **k):
        orig_init(self, *a, **k)
        spy.groups = self.groups

    monkeypatch.setattr(PPO, "__init__", init)
    monkeypatch.setattr(ppo_mod, "adam_step", spy)
    cfg = _transfer(hat_source, tmp_path / "t", updates=2, period=3, period_unit="step")
    cfg = replace(cfg, ppo=replace(cfg.ppo, kernels=kernels))
    norm_before = load_checkpoint(hat_source)["engine"]["obs_norm"]
    out = train(cfg, tmp_path / "t", progress=False)
    per_update = cfg.ppo.n_epochs * -(-cfg.batch_size // cfg.ppo.minibatch_size)  # 2 epochs x 2 minibatches
    assert len(stepped) == 2 * per_update
    g, p = {"gating", "critic"}, {"primitives", "critic"}
    assert stepped == [g, g, g, p, p, p, g, g]  # step 3 of update 0 starts the primitives; update 1 goes on
    assert read_config(out).method_kwargs["period_unit"] == "step"
    norm = load_checkpoint(out)["engine"]["obs_norm"]
    assert torch.equal(torch.as_tensor(norm["state"]["mean"]), torch.as_tensor(norm_before["state"]["mean"]))
    assert norm["goal"]["count"] > 1  # the goal's statistics restarted at the transfer and adapted
