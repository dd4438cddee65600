"""tools/restamp_removed_options.py rewrites a tree's records of the removed options once: atomically, idempotently,
in hatrl's own JSON layouts, and not at all when one file cannot be carried over or a training holds a run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest


def _config(method: str, method_kwargs: dict, init_from: str | None = None, **extra) -> dict:
    return {"config": {"method": method, "method_kwargs": method_kwargs, "init_from": init_from, "seed": 0,
                       "policy_kwargs": {"log_std_init": -1.307}, "ppo": {"lr": 2e-5}, **extra},
            "hatrl_version": "0.1.0", "versions": {"torch": "2.13.0+cpu"}}


def _write(path: Path, obj: object, **layout) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, **layout))
    return path


def _tree(tmp_path: Path) -> dict[str, Path]:
    t = tmp_path / "tree"
    hat = {"alpha": 0.01, "beta": 0.01, "dr_std_grad": True, "kl_max": 10.0, "ur_mode": "softmax"}
    files = {
        "hat": _write(t / "runs/pretrain/hat/seed0/config.json", _config("hat", hat), indent=2, sort_keys=True),
        "old_hat": _write(t / "runs/pretrain/hat-old/seed0/config.json", _config("hat", {"alpha": 0.5}),
                          indent=2, sort_keys=True),
        "transfer": _write(t / "runs/transfer/hat/seed0/config.json", _config("hat", {"period": 5}, "/src"),
                           indent=2, sort_keys=True),
        "mcp": _write(t / "runs/pretrain/mcp/seed0/config.json", _config("mcp", {}), indent=2, sort_keys=True),
        "rollout": _write(t / "rollouts/random-weights/x/pretrain/hat/seed0/rollout.json",
                          {"spread": 1.5, "config": _config("hat", dict(hat))["config"]}),
        "comparison": _write(t / "experiments/comparison.json",
                             {"experiment": "comparison", "series": [{"label": "HAT w/o DR", "method": "hat"}]},
                             indent=1),
        "ablation": _write(t / "experiments/ablation.json", {"experiment": "ablation", "series": [
            {"panel": "P", "label": label, "method": "hat"} for label in ("HAT", "HAT w/o DR", "HAT w/o DR, UR")]},
            indent=1),
    }
    packed = {"bytes": {"checkpoint.pt": 9, "config.json": files["hat"].stat().st_size}, "method": "hat",
              "source_bytes": {"config.json": files["hat"].stat().st_size}}
    files["packed"] = _write(files["hat"].parent / "PACKED.json", packed, indent=2, sort_keys=True)
    return files


def _snapshot(files: dict[str, Path]) -> dict[str, str]:
    return {k: p.read_text() for k, p in files.items()}


def test_a_tree_is_restamped_once_in_hatrls_layouts(restamp_tool, tmp_path, capsys):
    files = _tree(tmp_path)
    before = _snapshot(files)
    assert restamp_tool.main([str(tmp_path / "tree")]) == 0
    out = capsys.readouterr().out
    after = _snapshot(files)

    hat = json.loads(after["hat"])
    assert hat["config"]["method_kwargs"] == {"alpha": 0.01, "beta": 0.01, "kl_max": 10.0, "ur_mode": "softmax"}
    assert hat["restamped"][0]["changes"] == ["method_kwargs.dr_std_grad: true dropped (always on now)"]
    assert after["hat"] == json.dumps(hat, indent=2, sort_keys=True)  # the layout hatrl writes config.json in
    # a HAT pretraining made before runs recorded every kwarg: the bound of its time, written in
    assert json.loads(after["old_hat"])["config"]["method_kwargs"] == {"alpha": 0.5, "kl_max": 2.0}
    # a transfer's kwargs and MCP's never had either
    assert after["transfer"] == before["transfer"] and after["mcp"] == before["mcp"]
    rollout = json.loads(after["rollout"])
    assert "dr_std_grad" not in rollout["config"]["method_kwargs"] and after["rollout"] == json.dumps(rollout)
    assert json.loads(after["packed"])["bytes"] == {"checkpoint.pt": 9, "config.json": len(after["hat"].encode())}
    assert json.loads(after["packed"])["source_bytes"] == json.loads(before["packed"])["source_bytes"]
    assert [s["method"] for s in json.loads(after["ablation"])["series"]] == ["hat", "hat-no-dr", "hat-no-dr-ur"]
    assert after["comparison"] == before["comparison"]  # only the ablation's variants had keys to get
    assert out.count("re-stamped ") == 5 and "5 files rewritten" in out
    assert not list((tmp_path / "tree").rglob("*.tmp"))

    assert restamp_tool.main([str(tmp_path / "tree")]) == 0  # once only
    assert "nothing to re-stamp" in capsys.readouterr().out
    assert _snapshot(files) == after


def test_a_dry_run_writes_nothing(restamp_tool, tmp_path, capsys):
    files = _tree(tmp_path)
    before = _snapshot(files)
    assert restamp_tool.main([str(tmp_path / "tree"), "--dry-run"]) == 0
    assert capsys.readouterr().out.count("would re-stamp ") == 5
    assert _snapshot(files) == before


def test_a_run_made_with_dr_through_the_means_only_is_refused_and_nothing_is_written(restamp_tool, tmp_path, capsys):
    files = _tree(tmp_path)
    bad = _write(tmp_path / "tree/runs/pretrain/hat-drmean/seed0/config.json",
                 _config("hat", {"dr_std_grad": False, "kl_max": 10.0}), indent=2, sort_keys=True)
    before = _snapshot({**files, "bad": bad})
    assert restamp_tool.main([str(tmp_path / "tree")]) == 1
    err = capsys.readouterr().err
    assert "nothing written" in err and str(bad) in err and "dr_std_grad is false" in err
    assert "docs/decisions/hat-regularizers.md" in err
    assert _snapshot({**files, "bad": bad}) == before


def test_a_file_in_a_layout_hatrl_does_not_write_is_refused(restamp_tool, tmp_path, capsys):
    files = _tree(tmp_path)
    files["hat"].write_text(files["hat"].read_text().replace("\n", "\n\t"))  # still JSON, not hatrl's layout
    before = _snapshot(files)
    assert restamp_tool.main([str(tmp_path / "tree")]) == 1
    assert "layout" in capsys.readouterr().err
    assert _snapshot(files) == before


def test_a_run_that_a_training_holds_is_refused(restamp_tool, tmp_path, capsys):
    from hatrl.lock import run_lock

    files = _tree(tmp_path)
    before = _snapshot(files)
    with run_lock(files["hat"].parent, create=False):
        assert restamp_tool.main([str(tmp_path / "tree")]) == 1
    assert "running training" in capsys.readouterr().err
    assert _snapshot(files) == before


POLICY = {"n_primitives": 3, "primitive_trunk": [16], "primitive_branch": [16], "gating_state_hidden": [16],
          "gating_goal_hidden": [8], "gating_hidden": [16], "critic_hidden": [16]}


def test_a_run_made_before_the_removal_is_refused_until_restamped_then_resumes_bit_identically(restamp_tool, tmp_path):
    """A HAT run whose config records ``dr_std_grad: true`` (as every HAT pretraining made before the removal does):
    reading, evaluating or resuming it is one error naming the re-stamp; re-stamped, it reads as a run made today
    and resumes bit-identically with one that never recorded it."""
    import shutil

    import torch
    from conftest import tiny_config

    from hatrl.errors import RunDirError
    from hatrl.evaluation import evaluate
    from hatrl.runs import CHECKPOINT, read_config
    from hatrl.train import train

    def cfg(updates: int):
        return tiny_config("hatrl_test/DictCounter-v0", method="hat", total_steps=64 * updates, policy_kwargs=POLICY,
                           method_kwargs={"alpha": 0.5, "beta": 0.1})

    new = train(cfg(2), tmp_path / "new", progress=False)
    old = tmp_path / "old"
    shutil.copytree(new, old)
    meta = json.loads((old / "config.json").read_text())
    meta["config"]["method_kwargs"]["dr_std_grad"] = True
    (old / "config.json").write_text(json.dumps(meta, indent=2, sort_keys=True))
    refused = r"old/config.json records an option hatrl no longer has: dr_std_grad: removed .*restamp_removed_options"
    for attempt in (lambda: read_config(old), lambda: evaluate(old, episodes=1),
                    lambda: train(cfg(4), old, resume=True, progress=False)):
        with pytest.raises(RunDirError, match=refused):
            attempt()
    assert json.loads((old / "config.json").read_text()) == meta  # refused before anything was written

    assert restamp_tool.main([str(old)]) == 0
    assert read_config(old) == read_config(new)
    for run in (new, old):
        train(cfg(4), run, resume=True, progress=False)
    a, b = (torch.load(r / CHECKPOINT, weights_only=False)["engine"]["policy"] for r in (new, old))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
