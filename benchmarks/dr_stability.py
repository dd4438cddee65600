"""Does maximizing HAT's diversity term stay stable? Bounded DR against the unbounded KL, under Adam.

Optimizes ``alpha * DR + beta * UR`` of an :class:`~hatrl.policies.mcp.MCPPolicy` (MCP sizes, k = 8, an
Ant-sized state of 27 dims, goal 2, action 8) with Adam (PPO's lr 3e-4, eps 1e-5) on fresh random states each
step, with nothing else pulling against DR: the harshest case for a runaway. Four forms of DR, each applied
per state, primitive pair and action dimension before the mean:

* ``reflect``: ours, ``kl_max - |KL - kl_max|`` (:mod:`hatrl.algos.regularizers`);
* ``clip``: ``min(KL, kl_max)``;
* ``tanh``: a smooth squash, ``kl_max * tanh(KL / kl_max)``;
* ``unbounded``: the raw KL.

and, with ``--rl``, each again beside a dummy RL term (fit the composite mean to a fixed target policy
``a*(s) = tanh(M s)``), to see whether DR crowds it out. Measured on a fixed held-out batch of states: the raw
mean pairwise KL, DR in the variant's own (bounded) form, the primitives' min / max log-std (bounds
``[-4, 1]``), the largest ``|mu|`` and the fraction of log-stds pinned at the lower bound.

Run: ``python benchmarks/dr_stability.py [--steps 3000] [--rl]``; writes ``benchmarks/results/dr_stability.md``.

``--from-runs RUN [RUN ...]`` instead reads real PPO pretraining runs (``hatrl train --method hat`` or ``mcp``,
e.g. those of ``benchmarks/hat_transfer_ant.py``) and writes (or replaces) the section "In PPO pretraining" of
the same file, with ``dr_stability.png``: the per-update means of ``hat/pairwise_kl``, ``hat/dr``,
``hat/dr_above_bound``, ``hat/log_std_min``/``max`` and ``hat/mean_abs_max`` from progress.csv. It never trains.
"""

from __future__ import annotations

import argparse
import datetime
import platform
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from hatrl.algos.regularizers import DEFAULT_KL_MAX, bounded_diversity
from hatrl.distributions import off_diagonal_mean, pairwise_kl_per_dim
from hatrl.methods.hat import DEFAULT_ALPHA, DEFAULT_BETA
from hatrl.policies.composite_config import CompositeConfig
from hatrl.policies.mcp import MCPPolicy

S, G, A = 27, 2, 8
VARIANTS = ("reflect", "clip", "tanh", "unbounded")


def make_policy(variant: str, seed: int) -> MCPPolicy:
    torch.manual_seed(seed)
    box = lambda n: gym.spaces.Box(-np.inf, np.inf, (n,), np.float32)  # noqa: E731
    obs_space = gym.spaces.Dict({"state": box(S), "goal": box(G)})
    # reflect and unbounded run through the policy's own auxiliary_loss; clip and tanh are computed here.
    # MCP's sizes: the sizes these results were first measured with (the default preset was MCP's then).
    return MCPPolicy(obs_space, gym.spaces.Box(-1, 1, (A,), np.float32),
                     CompositeConfig(preset="mcp", alpha=DEFAULT_ALPHA, beta=DEFAULT_BETA,
                                     kl_max=None if variant == "unbounded" else DEFAULT_KL_MAX))


def dr_form(kl: torch.Tensor, variant: str) -> torch.Tensor:
    """Each variant's DR term from per-dimension pairwise KLs ``[B, k, k, A]``, as it is maximized."""
    if variant == "reflect":
        return DEFAULT_KL_MAX - (kl - DEFAULT_KL_MAX).abs()
    if variant == "clip":
        return kl.clamp(max=DEFAULT_KL_MAX)
    if variant == "tanh":
        return DEFAULT_KL_MAX * torch.tanh(kl / DEFAULT_KL_MAX)
    return kl


def objective_loss(policy: MCPPolicy, variant: str, obs: dict[str, torch.Tensor]) -> torch.Tensor:
    ev = policy.evaluate(obs, torch.zeros(obs["state"].shape[0], A), {})
    loss, _ = policy.auxiliary_loss(obs, ev)  # -alpha * DR - beta * UR
    if variant in ("clip", "tanh"):  # swap the reflected DR for the alternative, keep the UR term
        mu, log_std = ev.extras["prim_mean"], ev.extras["prim_log_std"]
        alt = off_diagonal_mean(dr_form(pairwise_kl_per_dim(mu, log_std), variant).sum(-1)).mean()
        reflected, _, _ = bounded_diversity(mu, log_std, DEFAULT_KL_MAX)
        loss = loss + policy.alpha * reflected.mean() - policy.alpha * alt
    return loss


def rl_loss(policy: MCPPolicy, obs: dict[str, torch.Tensor], target: torch.Tensor) -> torch.Tensor:
    """A dummy RL term: squared error of the composite mean to the target policy ``tanh(s @ target)``."""
    mean = policy.act(obs, {}, deterministic=True).actions
    return (mean - torch.tanh(obs["state"] @ target)).pow(2).sum(-1).mean()


@torch.no_grad()
def measure(policy: MCPPolicy, variant: str, obs: dict[str, torch.Tensor], target: torch.Tensor
            ) -> dict[str, float]:
    mu, log_std = policy.primitive_params(obs["state"])
    kl = pairwise_kl_per_dim(mu, log_std)
    return {"kl": off_diagonal_mean(kl.sum(-1)).mean().item(),
            "dr": off_diagonal_mean(dr_form(kl, variant).sum(-1)).mean().item(), "ls_min": log_std.min().item(),
            "ls_max": log_std.max().item(), "mu_max": mu.abs().max().item(),
            "pinned": (log_std < policy.log_std_min + 0.01).float().mean().item(),
            "rl_mse": rl_loss(policy, obs, target).item(),
            "finite": float(all(torch.isfinite(q).all() for q in policy.parameters()))}


def run(variant: str, with_rl: bool, steps: int, batch: int, seed: int, checkpoints: list[int]
        ) -> list[tuple[int, dict[str, float]]]:
    policy = make_policy(variant, seed)
    opt = torch.optim.Adam(policy.parameters(), lr=3e-4, eps=1e-5)
    gen = torch.Generator().manual_seed(seed + 1)
    target = torch.randn(S, A, generator=gen) / np.sqrt(S)
    held_out = {"state": torch.randn(1024, S, generator=gen), "goal": torch.randn(1024, G, generator=gen)}
    rows = [(0, measure(policy, variant, held_out, target))]
    for step in range(1, steps + 1):
        obs = {"state": torch.randn(batch, S, generator=gen), "goal": torch.randn(batch, G, generator=gen)}
        loss = objective_loss(policy, variant, obs)
        if with_rl:
            loss = loss + rl_loss(policy, obs, target)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if step in checkpoints:
            rows.append((step, measure(policy, variant, held_out, target)))
    return rows


PPO_SECTION = "## In PPO pretraining"


def _cell(p: dict[str, np.ndarray], key: str, fmt: str, extreme=np.nanmax) -> str:
    """``"extreme over the run (mean of the last 5 updates)"`` of one progress.csv column."""
    if key not in p:
        return "-"
    return f"{fmt.format(float(extreme(p[key])))} ({fmt.format(float(np.nanmean(p[key][-5:])))})"


def from_runs(runs: list[Path], out: Path) -> None:
    """Write the PPO-pretraining section of ``out`` (replacing an earlier one) and ``dr_stability.png``."""
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hatrl.analysis.curves import read_progress

    bound = DEFAULT_KL_MAX * A
    lines = [PPO_SECTION, "",
             f"{datetime.date.today().isoformat()} · `python benchmarks/dr_stability.py --from-runs "
             f"{' '.join(str(r) for r in runs)}` (reads progress.csv; the runs were trained by "
             "`benchmarks/hat_transfer_ant.py`, hatrl/AntContinuousGoal-v0, the engine's PPO defaults).", "",
             "Per update, the engine logs the mean over its minibatches of each metric: `hat/pairwise_kl` (the raw "
             "mean pairwise KL, summed over the 8 action dims), `hat/dr` (the reflected DR that is maximized, at "
             f"most {DEFAULT_KL_MAX:g} x 8 = {bound:g}), `hat/dr_above_bound` (fraction of (pair, dim, state) terms "
             "past kl_max), the primitives' extreme log-stds in a minibatch (bounds [-4, 1]) and largest |mean| "
             "(actions are clipped to [-1, 1]). `mcp` runs (alpha = beta = 0) show where the KL goes with no DR.", "",
             "| run | method | alpha | env steps | raw KL: max (final) | DR: max (final) | past bound: max (final) "
             "| min log-std: min (final) | max log-std: max (final) | max abs mean: max (final) | return (final) |",
             "|" + "---|" * 11]
    fig, axes = plt.subplots(1, 3, figsize=(15, 3.8))
    for run in runs:
        p = read_progress(run)
        cfg = json.loads((run / "config.json").read_text())["config"]
        mk = cfg.get("method_kwargs", {})
        alpha = mk.get("alpha", DEFAULT_ALPHA if cfg["method"] == "hat" else 0.0)
        x = p["env_steps"]
        cells = [_cell(p, "hat/pairwise_kl", "{:.3g}"), _cell(p, "hat/dr", "{:.3g}"),
                 _cell(p, "hat/dr_above_bound", "{:.1%}"), _cell(p, "hat/log_std_min", "{:.2f}", np.nanmin),
                 _cell(p, "hat/log_std_max", "{:.2f}"), _cell(p, "hat/mean_abs_max", "{:.3g}")]
        ret = float(np.nanmean(p["episode_return_mean"][-5:]))
        lines.append(f"| {run.name} | {cfg['method']} | {alpha:g} | {int(x[-1])} | {' | '.join(cells)} | {ret:.0f} |")
        style = "-" if cfg["method"] == "hat" else "--"
        (line,) = axes[0].plot(x, p["hat/pairwise_kl"], style, label=f"{run.name} raw KL")
        if cfg["method"] == "hat":
            axes[0].plot(x, p["hat/dr"], ":", color=line.get_color(), label=f"{run.name} DR")
        axes[1].plot(x, p["hat/dr_above_bound"], style, color=line.get_color(), label=run.name)
        if "hat/log_std_min" in p:
            axes[2].plot(x, p["hat/log_std_min"], style, color=line.get_color(), label=f"{run.name} min")
            axes[2].plot(x, p["hat/log_std_max"], style, color=line.get_color(), alpha=0.5)
    axes[0].axhline(bound, color="k", linewidth=0.8, label=f"DR bound {bound:g}")
    axes[0].set_yscale("log")
    for ax, title in zip(axes, ("mean pairwise KL (raw) and DR", "fraction of terms past kl_max",
                                "primitive log-std: min and max (faint) in a minibatch"), strict=True):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    fig.tight_layout()
    png = out.with_suffix(".png")
    fig.savefig(png, dpi=110)
    plt.close(fig)
    lines += ["", f"![DR in PPO pretraining]({png.name})", ""]
    text = out.read_text() if out.exists() else ""
    before, sep, rest = text.partition(PPO_SECTION)
    after = ""
    if sep:  # keep whatever follows the old section's next "## " heading (and hand-written findings in it)
        tail = rest.split("\n## ", 1)
        after = ("\n## " + tail[1]) if len(tail) > 1 else ""
        old_findings = rest.split("### Findings", 1)
        if len(old_findings) > 1 and not after:
            after = "\n### Findings" + old_findings[1]
    out.write_text(before.rstrip() + "\n\n" + "\n".join(lines) + after)
    print("\n".join(lines))
    print(f"wrote {out} and {png}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--from-runs", type=Path, nargs="+", help="summarize real PPO pretraining runs instead")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=128, help="random states per Adam step")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rl", action="store_true", help="also run each variant beside a dummy RL term")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "dr_stability.md")
    args = ap.parse_args()
    if args.from_runs:
        from_runs(args.from_runs, args.out)
        return
    torch.set_num_threads(1)
    checkpoints = sorted({s for s in (100, 300, 1000, 2000, args.steps) if s <= args.steps})
    header = ("| variant | step | mean pairwise KL (raw) | DR as optimized | min log-std | max log-std | max abs mu "
              "| log-stds at lower bound | dummy-RL MSE |")
    lines = [header, "|" + "---|" * 9]
    finals: dict[str, dict[str, float]] = {}
    t0 = time.perf_counter()
    for with_rl in ([False, True] if args.rl else [False]):
        for variant in VARIANTS:
            name = variant + (" + RL" if with_rl else "")
            rows = run(variant, with_rl, args.steps, args.batch, args.seed, checkpoints)
            finals[name] = rows[-1][1]
            for step, m in rows:
                lines.append(f"| {name} | {step} | {m['kl']:.4g} | {m['dr']:.4g} | {m['ls_min']:.3f} | "
                             f"{m['ls_max']:.3f} | {m['mu_max']:.3g} | {m['pinned']:.1%} | {m['rl_mse']:.4g} |")
            print(lines[-1], flush=True)
    elapsed = time.perf_counter() - t0
    bound = DEFAULT_KL_MAX * A
    summary = [f"- DR bound: {DEFAULT_KL_MAX} nats per pair and action dim, i.e. DR at most {bound:g} per pair "
               f"(A = {A}); log-std bounds [-4, 1]; alpha = {DEFAULT_ALPHA}, beta = {DEFAULT_BETA}."]
    for suffix in ([""] + ([" + RL"] if args.rl else [])):
        f = {v: finals[v + suffix] for v in VARIANTS}
        ours = f["reflect"]
        summary.append(
            f"- final{suffix or ' (DR alone)'}: raw KL " + ", ".join(f"{v} {m['kl']:.4g}" for v, m in f.items())
            + "; ratio to reflect: " + ", ".join(f"{v} {m['kl'] / ours['kl']:.3g}x" for v, m in f.items()
                                                if v != "reflect")
            + "; max |mu| " + ", ".join(f"{v} {m['mu_max']:.3g}" for v, m in f.items())
            + "; log-stds pinned at the lower bound " + ", ".join(f"{v} {m['pinned']:.1%}" for v, m in f.items())
            + f"; parameters finite: {all(m['finite'] == 1.0 for m in f.values())}.")
    text = "\n".join([
        "# DR stability: reflected (ours) vs clipped vs squashed vs unbounded pairwise KL under Adam", "",
        f"{datetime.date.today().isoformat()} · {platform.machine()} · {platform.processor() or 'cpu'} · "
        f"Python {platform.python_version()} · torch {torch.__version__} · 1 thread · {elapsed:.0f} s", "",
        f"Command: `python benchmarks/dr_stability.py --steps {args.steps} --batch {args.batch} --seed "
        f"{args.seed}{' --rl' if args.rl else ''}`", "",
        "Objective maximized: alpha * DR + beta * UR (and, in the `+ RL` rows, minus a dummy RL term: the squared "
        "error of the composite mean to a fixed target policy). MCPPolicy with MCP sizes (`preset=\"mcp\"`, k = 8), "
        f"Adam lr 3e-4, {args.batch} fresh random states per step, measured on 1024 held-out states.", "",
        *summary, "", *lines, ""])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print("\n".join(summary))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
