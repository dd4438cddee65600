"""Packed runs (`hatrl pack`): small, and for acting and transferring the same run as the original."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from hatrl.cli import main
from hatrl.errors import CheckpointError, RunDirError
from hatrl.evaluation import evaluate
from hatrl.pack import PACKED, PACKED_ENGINE_KEYS, PROGRESS_DIGITS, pack_run
from hatrl.runs import load_checkpoint
from hatrl.train import train
from tests.conftest import tiny_config


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """A finished composite pretraining on the Dict task (HAT: gating, primitives, goal and state statistics)."""
    d = tmp_path_factory.mktemp("pack") / "src"
    train(tiny_config("hatrl_test/DictCounter-v0", method="hat", total_steps=64 * 3), d, progress=False)
    return d


@pytest.fixture(scope="module")
def packed(source, tmp_path_factory):
    dest = tmp_path_factory.mktemp("packed") / "hat"
    pack_run(source, dest)
    return dest


def _same(a, b) -> bool:
    """Nested dicts of arrays, tensors and numbers equal exactly (keys, types and every value)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, torch.Tensor):  # torch.equal alone takes a float64 copy of float32 values as equal
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b)
    return type(a) is type(b) and a == b


def test_a_packed_checkpoint_keeps_what_acting_and_transfer_read_and_is_smaller(source, packed):
    full, slim = load_checkpoint(source), load_checkpoint(packed)
    assert sorted(slim["engine"]) == sorted(PACKED_ENGINE_KEYS)
    # every kept entry as it was: the policy's parameters (every one, no extra), the statistics acting and transfer
    # read and the counters, value for value and type for type
    for k in PACKED_ENGINE_KEYS:
        assert _same(slim["engine"][k], full["engine"][k]), k
    assert slim["observation_space"] == full["observation_space"] and slim["config"] == full["config"]
    assert (packed / "checkpoint.pt").stat().st_size < 0.6 * (source / "checkpoint.pt").stat().st_size
    info = json.loads((packed / PACKED).read_text())
    assert info["finished"] and info["updates"] == 3 and info["method"] == "hat"
    assert (packed / "config.json").read_bytes() == (source / "config.json").read_bytes()


def test_the_packed_progress_keeps_every_row_integers_exact_and_floats_to_the_stated_digits(source, packed):
    with open(source / "progress.csv") as fh:
        a = list(csv.DictReader(fh))
    with open(packed / "progress.csv") as fh:
        b = list(csv.DictReader(fh))
    assert len(a) == len(b) == 3 and list(a[0]) == list(b[0])
    for ra, rb in zip(a, b, strict=True):
        assert ra["update"] == rb["update"] and ra["env_steps"] == rb["env_steps"]
        for k, v in ra.items():
            try:
                x = float(v)
            except ValueError:  # text (the phase): as it was
                assert rb[k] == v, k
                continue
            if v.lstrip("-").isdigit() or x != x:
                assert rb[k] == v, k
            else:
                assert float(rb[k]) == pytest.approx(x, rel=10 ** (1 - PROGRESS_DIGITS)), k
                assert len(rb[k].lstrip("-").split("e")[0].replace(".", "").lstrip("0")) <= PROGRESS_DIGITS, k


def _actions_evaluated(run, monkeypatch) -> tuple[dict, np.ndarray]:
    """``evaluate(run)``'s result and the actions its episodes sent to the env: the counter env rewards every
    step alike, so its returns are the same for any policy, and only the actions tell two policies apart."""
    import gymnasium as gym

    env_cls = gym.spec("hatrl_test/DictCounter-v0").entry_point  # the class registered (conftest's, however imported)
    seen, step = [], env_cls.step

    def record(self, action):
        seen.append(np.array(action, dtype=np.float64))
        return step(self, action)

    monkeypatch.setattr(env_cls, "step", record)
    result = evaluate(run, episodes=2, seed=3)
    monkeypatch.setattr(env_cls, "step", step)
    return result, np.stack(seen)


def test_a_packed_run_evaluates_as_the_original(source, packed, monkeypatch):
    (a, acts_a), (b, acts_b) = (_actions_evaluated(r, monkeypatch) for r in (source, packed))
    assert a["returns"] == b["returns"] and a["env_steps_trained"] == b["env_steps_trained"]
    # the same policy through the same normalizer: the same actions, bit for bit; inside the action box, where
    # the env's clip would hide no difference of the means
    assert len(acts_a) >= 2 * 5 and np.array_equal(acts_a, acts_b)  # 2 episodes of 5 steps
    assert np.all(np.abs(acts_a) < 1) and len(np.unique(acts_a)) > 1


def test_a_transfer_from_a_packed_run_is_the_transfer_from_the_original_update_for_update(source, packed, tmp_path):
    runs = {}
    for name, src in (("full", source), ("packed", packed)):
        cfg = tiny_config("hatrl_test/DictCounter-v0", method="hat", init_from=str(src), total_steps=64 * 2, seed=4)
        runs[name] = train(cfg, tmp_path / name, progress=False)
    a, b = (load_checkpoint(runs[n])["engine"] for n in ("full", "packed"))
    assert all(torch.equal(a["policy"][k], b["policy"][k]) for k in a["policy"])
    pa, pb = ((runs[n] / "progress.csv").read_text().splitlines() for n in ("full", "packed"))
    drop = {"sps", "rollout_s", "update_s"}  # timings
    for la, lb in zip(pa[1:], pb[1:], strict=True):
        cols = pa[0].split(",")
        keep = [i for i, c in enumerate(cols) if c not in drop]
        assert [la.split(",")[i] for i in keep] == [lb.split(",")[i] for i in keep]


def test_a_packed_run_refuses_to_resume_and_a_pack_never_overwrites(source, packed, tmp_path, capsys):
    cfg = tiny_config("hatrl_test/DictCounter-v0", method="hat", total_steps=64 * 5)
    before = (packed / "checkpoint.pt").read_bytes()
    with pytest.raises(CheckpointError, match="packed run .* cannot be resumed"):
        train(cfg, packed, resume=True, progress=False)
    assert (packed / "checkpoint.pt").read_bytes() == before and "extended" not in (packed / "config.json").read_text()
    with pytest.raises(RunDirError, match="exists; choose a new destination"):
        pack_run(source, packed)
    assert (packed / "checkpoint.pt").read_bytes() == before
    with pytest.raises(RunDirError, match="packed already"):
        pack_run(packed, tmp_path / "again")
    with pytest.raises(RunDirError, match="outside the run"):
        pack_run(source, source / "inside")
    assert main(["pack", str(tmp_path / "nothing"), str(tmp_path / "x")]) == 2
    assert "not a hatrl run directory" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and not list(tmp_path.glob(".*packing"))
    assert main(["pack", str(source), str(tmp_path / "cli")]) == 0
    assert "packed" in capsys.readouterr().out and (tmp_path / "cli" / "checkpoint.pt").exists()


def _files(d):
    return {f.name: (f.stat().st_mtime_ns, f.read_bytes()) for f in sorted(d.iterdir())}


def test_evaluate_writes_nothing_into_a_packed_run_unless_told_where(packed, tmp_path, capsys):
    """A packed run is committed or shared: `hatrl evaluate` (the documented way to watch it) leaves it as it is
    and says so; ``--out DIR`` keeps the evaluation there."""
    before = _files(packed)
    assert main(["evaluate", str(packed), "--episodes", "1"]) == 0
    assert f"wrote nothing into the packed run {packed} (--out DIR keeps the evaluation)" in capsys.readouterr().out
    assert main(["evaluate", str(packed), "--episodes", "1", "--task", "hatrl_test/DictCounter-v0"]) == 0
    assert _files(packed) == before
    out = tmp_path / "evals" / "hat"
    assert main(["evaluate", str(packed), "--episodes", "1", "--out", str(out)]) == 0
    assert f"wrote {out / 'eval.json'}" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["eval.json", "eval_history.jsonl"]
    assert json.loads((out / "eval.json").read_text())["episodes"] == 1 and _files(packed) == before
