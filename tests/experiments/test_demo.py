"""`make demo`: transfers on the ant pair from the committed pretrainings (planning and the committed runs; the
run itself is the demo, timed in benchmarks/results/demo_time.md)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hatrl.config import config_diff
from hatrl.demo import (
    DEMO_EXPERIMENT,
    DEMO_METHODS,
    DEMO_PRETRAINED,
    DEMO_SEEDS,
    DEMO_TRANSFER_STEPS,
    PRETRAINED_DIR,
    check_pretrained,
    demo_scale,
)
from hatrl.errors import ConfigError
from hatrl.experiments.jobs import plan
from hatrl.experiments.work import checkpoint_updates
from hatrl.runs import read_config


def test_the_demo_transfers_from_the_committed_pretrainings_without_training_them():
    """What the demo plans, arm by arm: every arm's seeds train on the goals behind for the demo's budget, each
    transfer from the committed pretraining of its own method (copied in, never trained: the one pretraining job
    of each method is an import), Scratch from nothing; every final policy is evaluated, and every pretraining on
    its own task. No other run trains."""
    scale = demo_scale()
    graph, manifests = plan([DEMO_EXPERIMENT], scale)
    jobs = graph.jobs
    series = {s["method"]: s for s in manifests[0]["series"]}
    assert sorted(series) == sorted(DEMO_METHODS) and len(manifests[0]["series"]) == len(DEMO_METHODS)
    imports = {j.id: j for j in jobs.values() if j.kind == "import"}
    committed = sorted(str(PRETRAINED_DIR / v) for v in DEMO_PRETRAINED.values())
    assert sorted(j.source for j in imports.values()) == committed
    finals = set()
    for method, s in series.items():
        assert s["target"] == "TransAntContinuousGoal" and sorted(s["seeds"]) == [str(i) for i in range(DEMO_SEEDS)]
        for seed, r in s["seeds"].items():
            job = jobs[r["run"]]
            assert job.kind == "train" and job.seed == int(seed) and job.steps == DEMO_TRANSFER_STEPS, (method, seed)
            assert job.config["task"] == "hatrl/TransAntContinuousGoal-v0", (method, seed)
            if method == "scratch":
                assert job.init_from is None and r["pretrain"] is None
            else:  # both seeds of a transfer from the one committed pretraining (seed 0) of its method
                src = imports[job.init_from]
                assert job.init_from == r["pretrain"] and src.seed == 0, (method, seed)
                assert src.source == str(PRETRAINED_DIR / DEMO_PRETRAINED[f"AntContinuousGoal/{s['pretrain_method']}"])
            assert jobs[r["rollouts"]["evaluate"]].rollout["run"] == job.id, (method, seed)
            finals.add(job.id)
    assert {j.id for j in jobs.values() if j.kind in ("train", "extend")} == finals  # nothing else trains
    evaluated = {(j.rollout["kind"], j.rollout["run"]) for j in jobs.values() if j.kind == "rollout"}
    assert {("evaluate-source", i) for i in imports} <= evaluated
    keep = [jobs[r["run"]] for r in series["hat-keep"]["seeds"].values()]
    assert all(j.config["method_kwargs"]["keep_gating"] and j.config["method_kwargs"]["keep_goal_norm"]
                        for j in keep)
    full, _ = plan([DEMO_EXPERIMENT], demo_scale(full=True))
    assert sorted(j.kind for j in full.jobs.values() if j.id.startswith("runs/pretrain/")) == ["train", "train"]
    with pytest.raises(ConfigError, match="at least one PPO rollout"):
        demo_scale(100)


def test_the_committed_pretrainings_are_the_demo_scales_finished_pretraining_jobs():
    """What the demo's import jobs check at run time, checked here: a change of the standard scale's settings that
    the committed runs no longer match fails this test, not a newcomer's demo."""
    scale = demo_scale()
    check_pretrained(scale)
    graph, _ = plan([DEMO_EXPERIMENT], scale)
    for job in (j for j in graph.jobs.values() if j.kind == "import"):
        src = Path(job.source)
        assert read_config(src).seed == 0 and checkpoint_updates(src) == read_config(src).num_updates
        assert config_diff(read_config(src).to_dict(), job.train_config(src).to_dict()) == []
        assert (src / "PACKED.json").exists() and (src / "eval.json").exists()


def test_a_demo_without_its_committed_runs_says_how_to_go_on(tmp_path, monkeypatch):
    import hatrl.demo as demo

    monkeypatch.setattr(demo, "PRETRAINED_DIR", tmp_path)
    with pytest.raises(ConfigError, match="committed under pretrained/.*hatrl demo --full"):
        check_pretrained(demo.demo_scale())


def test_a_demo_into_an_older_demos_results_is_refused_before_it_runs(tmp_path, capsys):
    import json

    from hatrl.cli import main

    (tmp_path / "demo" / "experiments").mkdir(parents=True)
    (tmp_path / "demo" / "experiments" / "comparison.json").write_text(json.dumps({"scale": {"name": "demo"}}))
    assert main(["demo", "--out", str(tmp_path / "demo"), "--quiet", "--no-clips"]) == 2
    assert "earlier version of the demo" in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "demo").rglob("*")) == ["comparison.json", "experiments"]


@pytest.mark.parametrize("name", ["hat", "mcp"])
def test_hatrl_transfer_from_a_committed_pretraining_works_right_after_a_clone(name, tmp_path, capsys):
    """The README's command, one PPO update: the first updates of both methods train the gating, so the
    primitives are still the committed ones, exactly."""
    import torch

    from hatrl.cli import main
    from hatrl.runs import load_checkpoint

    src = PRETRAINED_DIR / DEMO_PRETRAINED[f"AntContinuousGoal/{name}"]
    out = tmp_path / "transfer"
    code = main(["transfer", "--from", str(src), "--task", "hatrl/TransAntContinuousGoal-v0", "--method", name,
                 "--steps", "512", "--n-steps", "512", "--minibatch-size", "256", "--quiet", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    before, after = (load_checkpoint(d)["engine"]["policy"] for d in (src, out))
    prims = [k for k in before if k.startswith("primitives.")]
    assert prims and all(torch.equal(before[k], after[k]) for k in prims)
    assert any(not torch.equal(before[k], after[k]) for k in before if k.startswith("gating."))


def test_finetune_from_the_committed_flat_pretraining_starts_from_its_parameters_and_trains_them(tmp_path, capsys):
    """One update at a learning rate of 1e-6: Adam moves each parameter by about the learning rate a step (2
    minibatch steps here), so the finetuned policy is the committed one to within 1e-5 (a fresh initialization is
    ~0.1 away) and yet not equal to it (the update trained it: a run that trained nothing would be equal)."""
    from hatrl.cli import main
    from hatrl.runs import load_checkpoint

    src = PRETRAINED_DIR / "ant" / "flat"
    out = tmp_path / "finetune"
    code = main(["transfer", "--from", str(src), "--task", "hatrl/TransAntContinuousGoal-v0", "--method", "finetune",
                 "--steps", "512", "--n-steps", "512", "--minibatch-size", "256", "--n-epochs", "1", "--lr", "1e-6",
                 "--quiet", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    assert load_checkpoint(out)["engine"]["counters"]["update_idx"] == 1
    before, after = (load_checkpoint(d)["engine"]["policy"] for d in (src, out))
    assert before.keys() == after.keys()
    moved = {k: (after[k] - before[k]).abs().max().item() for k in before if before[k].is_floating_point()}
    assert max(moved.values()) < 1e-5, max(moved.items(), key=lambda kv: kv[1])
    trained = [k for k, d in moved.items() if d > 0]
    assert any(k.startswith("mean_net.") for k in trained) and any(k.startswith("critic.") for k in trained), trained
