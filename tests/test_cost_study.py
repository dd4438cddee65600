"""benchmarks/cost_study.py: its candidate table names only real ``hatrl train`` options, its base runs today's
settings, and its summary computes CPU-seconds, goals and the screening verdict right on fabricated runs (the rule's
error rate checked by simulation)."""

from __future__ import annotations

import dataclasses
import json
import random
import statistics
from pathlib import Path

import pytest

from tests.conftest import script_module

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def cs():
    yield from script_module("benchmarks/cost_study.py")


def test_every_candidate_is_a_valid_hatrl_train_config(cs):
    assert {c.phase for c in cs.CANDIDATES.values()} == set(cs.PHASES)
    for c in cs.CANDIDATES.values():
        cs.check(c)  # raises on an unknown option, a bad value or another batch


@pytest.mark.parametrize("phase, kw, match", [
    ("flat", {"ppo": {"minibatch": 64}}, r"unknown PPO option.*minibatch"),
    ("flat", {"train": {"n_env": 4}}, r"unknown TrainConfig option.*n_env"),
    ("hat-pretrain", {"policy_kwargs": {"n_primitive": 4}}, r"unknown policy kwarg.*n_primitive"),
    ("flat", {"policy_kwargs": {"n_primitives": 4}}, r"unknown policy kwarg.*n_primitives"),
    ("hat-transfer", {"policy_kwargs": {"n_primitives": 4}}, r"builds its source networks"),
    ("flat", {"ppo": {"minibatch_size": 0}}, r"minibatch-size must be > 0"),
    ("flat", {"ppo": {"n_steps": 256}}, r"not 512"),
])
def test_a_bad_candidate_fails_with_what_is_wrong(cs, phase, kw, match):
    with pytest.raises(ValueError, match=match):
        cs.check(cs.Candidate("bad", phase, "", **kw))


def test_list_refuses_a_table_with_an_unknown_option(cs, monkeypatch):
    monkeypatch.setitem(cs.CANDIDATES, ("flat", "bad"), cs.Candidate("bad", "flat", "", ppo={"epochs": 5}))
    with pytest.raises(SystemExit, match="unknown PPO option.*epochs"):
        cs.main(["--list"])


def test_the_base_runs_todays_settings(cs):
    from hatrl.config import PPOConfig
    from hatrl.presets import preset

    v1 = preset("standard-v1")["transfer"]  # the base is standard-v1's, whatever `standard` names

    for phase, run in (("flat", "pretrained/ant/flat"), ("hat-pretrain", "pretrained/ant/hat")):
        committed = json.loads((ROOT / run / "config.json").read_text())["config"]
        committed["ppo"] = dataclasses.asdict(PPOConfig(**committed["ppo"]))  # older runs lack newer defaults
        cfg = cs.resolved(cs.CANDIDATES[(phase, "base")]).to_dict()
        for k in ("task", "method", "n_envs", "ppo", "policy_kwargs", "method_kwargs"):
            assert cfg[k] == committed[k], (phase, k)
    for seed, src in ((200, "pretrained/ant/hat"), (201, "pretrained/ant/seed3/hat")):
        source = json.loads((ROOT / src / "config.json").read_text())["config"]
        cfg = cs.resolved(cs.CANDIDATES[("hat-transfer", "base")], seed).to_dict()
        assert cfg["init_from"] == str(ROOT / src) and cfg["policy_kwargs"] == source["policy_kwargs"]
        assert cfg["ppo"] == dataclasses.asdict(PPOConfig(**{**source["ppo"], **v1["hat"]["ppo"]}))
        assert v1["hat"]["method"].items() <= cfg["method_kwargs"].items()
    for phase, arm in (("mcp-transfer", "mcp"), ("finetune-transfer", "finetune"), ("oc-transfer", "option-critic")):
        src = cs.source(cs.CANDIDATES[(phase, "base")], 200)
        source = json.loads((src / "config.json").read_text())["config"]
        cfg = cs.resolved(cs.CANDIDATES[(phase, "base")]).to_dict()
        assert cfg["method"] == arm and cfg["init_from"] == str(src)
        assert cfg["ppo"] == dataclasses.asdict(PPOConfig(**{**source["ppo"], **v1[arm].get("ppo", {})})), phase
        assert v1[arm].get("method", {}).items() <= cfg["method_kwargs"].items(), phase


def test_lr_scale_scales_every_group(cs):
    ppo = cs.resolved(cs.CANDIDATES[("hat-transfer", "env4-mb64-lr2")]).ppo
    assert (ppo.lr, ppo.group_lr, ppo.n_steps, ppo.minibatch_size) == (4e-5, {"gating": 4e-4}, 128, 64)


def _fabricate(kept: Path, cand: str, seed: int, offset: float, update_s: float, cpu_wall: float | None) -> None:
    """A finished 1M flat run: every update 0.3 + ``update_s`` engine seconds, goals ``steps / 1e5 + offset``."""
    d = kept / "flat" / cand / f"seed{seed}"
    d.mkdir(parents=True)
    (d / "config.json").write_text("{}")
    n = 1_000_000 // 512
    rows = ["update,env_steps,episode_return_mean,rollout_s,update_s"]
    rows += [f"{u},{u * 512},1000,0.3,{update_s}" for u in range(1, n + 1)]
    (d / "progress.csv").write_text("\n".join(rows) + "\n")
    evals = [u for u in range(98, n + 1, 98)] + [n]
    (d / "evals.jsonl").write_text("".join(json.dumps(
        {"update": u, "env_steps": u * 512, "return_mean": 1000.0, "wall_s": 5.0,
         "info_at_end_mean": {"goals_reached": u * 512 / 1e5 + offset}}) + "\n" for u in evals))
    if cpu_wall is not None:
        (d / "cpu.jsonl").write_text(json.dumps({"from_update": 0, "to_update": n, "user_s": 90 * cpu_wall,
                                                 "sys_s": 10 * cpu_wall, "wall_s": 100.0, "rc": 0}) + "\n")


def test_the_summary_on_fabricated_runs(cs, tmp_path):
    kept = tmp_path / "cost_study"
    for seed, offset, rec in ((200, -1.0, 1.0), (201, 0.0, 1.0), (202, 1.0, None)):  # one without a CPU record
        _fabricate(kept, "base", seed, offset, 0.2, rec)
    _fabricate(kept, "mb64", 200, 0.0, 0.1, 0.5)  # equal skill, 0.4 engine s per update, half of it on the CPU
    _fabricate(kept, "mb128", 200, -10.0, 0.1, 1.0)  # much worse
    (tmp_path / "cost_study.md").write_text("old\n\n## Findings\n\nkept by hand\n")
    text = cs.summarize(cs.Paths(tmp_path / "runs", tmp_path))
    table = text[:text.index("## The candidates")].splitlines()
    rows = {r[0]: r for r in ([c.strip() for c in ln.strip().strip("|").split("|")] for ln in table
                              if ln.startswith("| "))}
    base, mb64, mb128 = rows["base"], rows["mb64"], rows["mb128"]
    assert base[3] == f"{1000 * 0.5 / 512:.3f}" and mb64[3] == f"{1000 * 0.4 * 0.5 / 512:.3f}"
    assert mb64[4] == "0.40" and mb128[4] == "0.80"
    assert base[5] == "2.5 (1.5, 2.5, 3.5)" and base[7] == "10.0 (9.0, 10.0, 11.0)"  # @250k (250,880), @1M (999,936)
    assert mb64[8].startswith("no worse to 999k") and mb128[8].startswith("worse at 16 of 16")
    assert base[9] == "1.00" and mb64[9] == "0.50"
    assert text.endswith("## Findings\n\nkept by hand\n")
    assert (tmp_path / "cost_study.png").exists() and len((tmp_path / "cost_study.csv").read_text().splitlines()) \
        == 1 + 5 * 20


def test_the_summary_without_runs_says_so(cs, tmp_path):
    text = cs.summarize(cs.Paths(tmp_path / "runs", tmp_path))
    assert "No runs yet" in text and cs.LAUNCH in text and not (tmp_path / "cost_study.png").exists()


@pytest.mark.parametrize("rho", [0.0, 1.0])
def test_the_screening_rule_passes_equal_arms_as_stated_and_fails_worse_ones(cs, rho):
    """Normal noise at 16 evaluations, 3 seeds a side, independent between evaluations (Bonferroni's worst case) or
    all one per-seed offset (rho 1): equal arms pass about 1 - ALPHA of the time; with independent noise an arm 3 sd
    lower fails."""
    rng, points = random.Random(0), [250_880 + 50_176 * i for i in range(16)]

    def curves(shift: float) -> list[dict[int, float]]:
        out = []
        for _ in range(3):
            seed_offset = rng.gauss(0, 1)
            out.append({p: 5.0 + shift + rho**0.5 * seed_offset + (1 - rho) ** 0.5 * rng.gauss(0, 1) for p in points})
        return out

    equal = statistics.fmean(bool(cs.screen(curves(0.0), curves(0.0)).passed) for _ in range(1500))
    assert equal >= 1 - cs.ALPHA - 0.025, equal  # 1500 trials: a standard error of 0.008
    if rho == 0.0:
        assert statistics.fmean(bool(cs.screen(curves(0.0), curves(-3.0)).passed) for _ in range(300)) <= 0.05
    assert cs.screen(curves(0.0)[:1], curves(0.0)).passed is None  # one base seed: no spread to judge with


def test_runs_go_seed_by_seed_in_the_order_given(cs, capsys, tmp_path):
    cs.main(["--phase", "flat", "--only", "mb64,base", "--seeds", "200,201", "--runs", str(tmp_path), "--list"])
    runs = [line.split(":")[0] for line in capsys.readouterr().out.splitlines() if line.startswith("flat/")]
    assert runs == ["flat/mb64 seed 200", "flat/base seed 200", "flat/mb64 seed 201", "flat/base seed 201",
                    "flat/base seed 202"]
