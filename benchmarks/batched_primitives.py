"""k primitive networks as one batched module, or as a loop over k separate MLPs? Forward + backward time.

Times one training step's worth of work (forward, a sum loss, backward) of ``k`` MLPs of one shape on a shared
input, at minibatch sizes 64 (PPO's minibatch) and 2048 (a rollout's batch), for MCP/HAT's
:class:`hatrl.policies.networks.BatchedMLP` with its fused first layer, Option-Critic/MLSH's (the same class,
unfused) and a ``ModuleList`` of ``k`` :func:`hatrl.policies.networks.mlp` networks (the layout most public MCP code
uses). The three run interleaved in one process, one torch thread, medians of ``--reps`` rounds; the ratio
(loop / batched) is what to read.

    python benchmarks/batched_primitives.py            # ~1 min here

Writes ``benchmarks/results/batched_primitives.md``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import platform
import statistics
import time
from pathlib import Path

import torch
from torch import nn

from hatrl.policies.networks import BatchedMLP, mlp

RESULTS = Path(__file__).resolve().parent / "results" / "batched_primitives.md"


class Loop(nn.Module):
    """k separate MLPs, called one after the other: ``x [B, in] -> [k, B, out]``."""

    def __init__(self, k: int, in_dim: int, hidden: list[int], out_dim: int) -> None:
        super().__init__()
        self.nets = nn.ModuleList(mlp(in_dim, hidden, out_dim, "relu") for _ in range(k))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.stack([n(x) for n in self.nets])


def _step_us(net: nn.Module, x: torch.Tensor) -> float:
    t0 = time.perf_counter_ns()
    net.zero_grad(set_to_none=True)
    net(x).sum().backward()
    return (time.perf_counter_ns() - t0) / 1e3


def _cpu() -> str:
    from hatrl.runs import cpu_name

    return cpu_name()


CONFIGS = {
    "HAT/MCP default: 8 heads on the shared 256 trunk": (256, [], 16),
    "MCP preset: 8 branches of 256 on the 256 trunk": (256, [256], 16),
    "Option-Critic / MLSH: 8 MLPs 64x64 on the ant's state": (29, [64, 64], 8),
}
"""(input size, hidden sizes, output size) of each member: the shapes the policies batch (mean + log-std heads)."""


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--k", type=int, default=8, help="members (HAT's default 8 primitives)")
    p.add_argument("--reps", type=int, default=200)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(0)
    rows = []
    for name, (in_dim, hidden, out_dim) in CONFIGS.items():
        nets = {"loop of k MLPs": Loop(args.k, in_dim, hidden, out_dim),
                "BatchedMLP, fused (MCP/HAT)": BatchedMLP(args.k, in_dim, hidden, out_dim, "relu",
                                                         fused_first_layer=True),
                "BatchedMLP (Option-Critic/MLSH)": BatchedMLP(args.k, in_dim, hidden, out_dim, "relu")}
        for batch in (64, 2048):
            x = torch.randn(batch, in_dim)
            times: dict[str, list[float]] = {n: [] for n in nets}
            reps = args.reps if batch == 64 else max(10, args.reps // 10)
            for _ in range(5):
                for net in nets.values():
                    _step_us(net, x)  # warm up
            for _ in range(reps):
                for n, net in nets.items():
                    times[n].append(_step_us(net, x))
            med = {n: statistics.median(t) for n, t in times.items()}
            loop = med["loop of k MLPs"]
            rows += [f"| {name} | {batch} | {n} | {m:.0f} | {loop / m:.2f}x |" for n, m in med.items()]
    text = "\n".join([
        "# Batched primitives vs a loop of separate MLPs", "",
        f"`python benchmarks/batched_primitives.py --k {args.k} --reps {args.reps}`", "",
        f"Machine: {_cpu()}, {platform.platform()}, Python {platform.python_version()}, torch {torch.__version__}, "
        f"1 torch thread; {dt.date.today().isoformat()}. Median µs of forward + backward of a sum loss over "
        f"{args.k} members; *speed-up*: the loop's time over the row's.", "",
        "| members | minibatch | networks | µs | speed-up |", "|---|---:|---|---:|---:|", *rows, ""])
    RESULTS.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
