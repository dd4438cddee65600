"""`make demo`: the comparison experiment on the ant pair at demo scale (planning only; the run itself is the demo)."""

from __future__ import annotations

import pytest

from hatrl.demo import DEMO_METHODS, DEMO_PRETRAIN_FACTOR, DEMO_TRANSFER_STEPS, demo_scale
from hatrl.errors import ConfigError
from hatrl.experiments.jobs import est_seconds, plan
from hatrl.experiments.specs import EXPERIMENTS


def test_demo_plan_is_hat_beside_mcp_and_scratch_on_the_ant_pair():
    scale = demo_scale()
    graph, manifests = plan([EXPERIMENTS["comparison"]], scale, methods=DEMO_METHODS)
    # every final policy evaluated, and both pretrained ones on the source task
    assert sorted(j.split("/")[1] for j in graph.jobs) == ["evaluate"] * 3 + ["evaluate-source"] * 2 + [
        "pretrain", "pretrain", "scratch", "transfer", "transfer"]
    src = [j for j in graph.jobs.values() if j.id.split("/")[1] == "evaluate-source"]
    assert sorted(j.rollout["run"] for j in src) == sorted(j for j in graph.jobs if j.startswith("runs/pretrain/"))
    assert all(j.deps == (j.rollout["run"],) for j in src)
    assert {s["label"] for s in manifests[0]["series"]} == {"HAT", "MCP", "Scratch"}
    assert {s["target"] for s in manifests[0]["series"]} == {"TransAntContinuousGoal"}
    assert scale.seeds == 1 and scale.pretrain_steps == DEMO_PRETRAIN_FACTOR * DEMO_TRANSFER_STEPS
    # the longest chain (HAT pretraining then transfer) fits the 15-minute budget with room for start-up
    assert max(graph.critical_path().values()) < 10 * 60
    assert sum(est_seconds(j) for j in graph.jobs.values()) / 2 < 12 * 60
    with pytest.raises(ConfigError, match="at least one PPO rollout"):
        demo_scale(100)
