"""benchmarks/transfer_study.py: every arm's candidates build a ``hatrl`` command from their arm's source (Scratch
none), Option-Critic and MLSH wait for their packed pretrainings, and naming one whose source is missing is
refused with the command that makes it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hatrl.methods.hat import SOURCE_BLEND_UPDATES
from tests.conftest import script_module

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture()
def ts(tmp_path, monkeypatch):
    for mod in script_module("benchmarks/transfer_study.py"):
        monkeypatch.setattr(mod, "ROOT", tmp_path)  # sources are looked up under the repository root
        yield mod


def _pack(root: Path, rel: str) -> None:
    (root / rel).mkdir(parents=True)
    (root / rel / "config.json").write_text(json.dumps({"config": {"policy_kwargs": {"hidden": [8]}}}))


def test_every_arm_has_sources_and_the_same_size_of_learning_rate_grid(ts):
    arms = {c.arm for c in ts.CANDIDATES.values()}
    assert arms == {"hat", "mcp", "finetune", "scratch", "option-critic", "mlsh"}
    assert arms - {"scratch"} <= set(ts.SOURCES)
    for arm in ("option-critic", "mlsh", "finetune", "scratch"):
        assert len([c for c in ts.CANDIDATES.values() if c.arm == arm and set(c.ppo) <= {"lr"}
                    and not c.method_kwargs and not c.policy_kwargs]) == 3, arm


@pytest.mark.parametrize("name, method, lr", [("option-critic-lr6e-5", "option-critic", "6e-05"),
                                              ("mlsh-lr2e-4", "mlsh", "0.0002")])
def test_the_hierarchical_baselines_transfer_from_their_packed_pretraining(ts, tmp_path, name, method, lr):
    _pack(tmp_path, ts.SOURCES[method][0])
    cmd = ts.train_cmd(ts.CANDIDATES[name], 100, 1024, tmp_path / "out")
    i = cmd.index("transfer")
    assert cmd[i:i + 5] == ["transfer", "--from", str(tmp_path / ts.SOURCES[method][0]), "--method", method]
    assert cmd[cmd.index("--lr") + 1] == lr and cmd[cmd.index("--seed") + 1] == "100"
    assert "--policy-kwargs" not in cmd  # the networks are the source's


def test_scratch_trains_a_flat_policy_without_a_source(ts, tmp_path):
    cmd = ts.train_cmd(ts.CANDIDATES["scratch-lr6e-5"], 101, 1024, tmp_path / "out")
    assert "train" in cmd and "--from" not in cmd and cmd[cmd.index("--method") + 1] == "gaussian"


def test_a_named_candidate_without_its_pretraining_is_refused_with_the_command_that_makes_it(ts, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        ts.main(["--candidates", "mlsh-base", "--list", "--runs", str(tmp_path / "runs")])
    msg = str(e.value.code)
    assert "pretrained/ant/seed1/mlsh" in msg and "--methods mlsh --only-phases pretrain --only-seeds 1" in msg
    assert "hatrl pack" in msg and not (tmp_path / "runs").exists()
    # the default (every candidate) skips them, saying so, and lists the others
    for arm in ("hat", "mcp", "finetune"):
        for src in ts.SOURCES[arm]:
            _pack(tmp_path, src)
    ts.main(["--list", "--runs", str(tmp_path / "runs")])
    out, err = capsys.readouterr()
    assert "option-critic-base skipped" in err and "mlsh-lr1e-3 skipped" in err
    assert "hat-base seed 100" in out and "option-critic-base seed" not in out


def test_a_mean_gates_candidate_starts_the_fresh_gating_at_its_own_sources_average_blend(ts, tmp_path):
    for seed, src, w in ((100, ts.SOURCES["hat"][0], (0.1, 0.3)), (101, ts.SOURCES["hat"][1], (0.2, 0.4))):
        _pack(tmp_path, src)
        rows = ["update,hat/weight_0,hat/weight_1,hat/weight_entropy", "1,0.9,0.9,0.5"]  # older: averaged out
        n = SOURCE_BLEND_UPDATES
        rows += [f"{u},{w[0] + d},{w[1] - d},0.5" for u, d in zip(range(2, 2 + n), (0.01, -0.01) * (n // 2),
                                                                 strict=True)]
        (tmp_path / src / "progress.csv").write_text("\n".join(rows) + "\n")
        cmd = ts.train_cmd(ts.CANDIDATES["hat-glr2e-4-keepcritic-meangates"], seed, 1024, tmp_path / "out")
        pk = json.loads(cmd[cmd.index("--policy-kwargs") + 1])
        assert pk["hidden"] == [8]  # the source's networks, with the gates' start added
        assert pk["gating_init_weights"] == pytest.approx(list(w))
        assert json.loads(cmd[cmd.index("--method-kwargs") + 1]) == {"keep_critic": True, "gating_start": "uniform"}
    (tmp_path / "flat").mkdir()
    (tmp_path / "flat" / "progress.csv").write_text("update,episode_return_mean\n1,5\n")
    with pytest.raises(ValueError, match="no gate weights"):
        ts.source_mean_weights(tmp_path / "flat")


def test_the_list_says_a_kept_run_is_done_where_its_run_directory_is_gone(ts, tmp_path, monkeypatch, capsys):
    for src in ts.SOURCES["finetune"]:
        _pack(tmp_path, src)
    monkeypatch.setattr(ts, "KEPT", tmp_path / "kept")
    (tmp_path / "kept" / "finetune-base" / "seed100").mkdir(parents=True)
    (tmp_path / "kept" / "finetune-base" / "seed100" / "progress.csv").write_text("update\n1\n2\n")
    ts.main(["--list", "--candidates", "finetune-base,finetune-lr6e-5", "--runs", str(tmp_path / "runs")])
    out = capsys.readouterr().out
    assert "finetune-base seed 100: kept (2 updates; the run directory is gone)" in out
    assert "finetune-lr6e-5 seed 100: 0 updates done" in out


def _comparison_run(root: Path, rel: str, returns: list[float], goals: float | None, skill: bool = False) -> None:
    """A comparison run under ``root`` (a results directory): progress rows every 512 env steps with the given
    training returns, and its 1M evaluation with ``goals`` (None: not evaluated yet, so not finished)."""
    d = root / "runs" / rel
    d.mkdir(parents=True)
    head = "update,env_steps,episode_return_mean" + (",episode_skill_mean" if skill else "")
    rows = [f"{i + 1},{(i + 1) * 512},{r}" + (f",{r / 1000}" if skill else "") for i, r in enumerate(returns)]
    (d / "progress.csv").write_text("\n".join([head, *rows]) + "\n")
    if goals is not None:
        ev = root / "rollouts" / "evaluate" / "episodes10" / rel
        ev.mkdir(parents=True)
        (ev / "rollout.json").write_text(json.dumps({"info_at_end_mean": {"goals_reached": goals}}))


def test_the_comparison_table_gives_each_arms_finished_seeds_before_and_after(ts, tmp_path):
    t = "transfer/TransAntContinuousGoal"
    stand, walk = [950.0] * 600, [950.0] * 100 + [1200.0] * 500  # walks from update 101: 51,712 env steps
    _comparison_run(tmp_path, f"{t}/finetune/1M/from-x/seed0", stand, 4.0)
    _comparison_run(tmp_path, f"{t}/finetune/1M/from-x/seed1", walk, 8.0)
    _comparison_run(tmp_path, f"{t}/finetune/1M/from-x/seed2", walk, None)  # still running: left out
    _comparison_run(tmp_path, f"{t}/finetune-lr6e-05/1M/from-x/seed0", walk, 10.0, skill=True)
    table = ts.comparison_table(tmp_path).splitlines()
    before = next(r for r in table if r.startswith("| before") and "| Finetune |" in r)
    after = next(r for r in table if r.startswith("| after") and "| Finetune |" in r)
    assert "| 2 | 6.0 [4.0, 8.0] |" in before and "s0 never, s1 51k" in before
    assert "| 1 | 10.0 [10.0, 10.0] | 1200 [1200, 1200] | 1.2 [1.2, 1.2] | s0 51k |" in after
    assert "| after (adopted) | HAT | 0 | – |" in "\n".join(table)  # no run of an arm: said, not dropped
