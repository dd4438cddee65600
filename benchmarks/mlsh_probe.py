"""Does an MLSH master steer? Its choice probabilities against the goal's direction, from a run's checkpoint.

States come from one episode of the run's deterministic policy on its task (``--steps`` env steps, every
``--every``-th kept); in each, the goal is replaced by one ``--distance`` m away at each of ``--angles`` directions
(the observation's frame), normalized by the run's frozen statistics, and the master's softmax averaged over the
states. A master that steers gives each direction its own choice; one whose probabilities do not move with the
angle ignores the goal (``mlsh_diagnosis.md``, section 1's probe), whatever its entropy.

    python benchmarks/mlsh_probe.py runs/calibration/ant-mlsh-steer/mlsh/seed300 [RUN ...]

Prints a table per run (rows: angle, columns: sub-policy) and each choice's spread across the angles (max - min).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch


def probe(run: str, steps: int = 300, every: int = 5, angles: int = 8, distance: float = 5.0,
          seed: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """``(angles [A], probabilities [A, k])`` of the master of MLSH run ``run`` (module docstring)."""
    import gymnasium as gym

    import hatrl.envs  # noqa: F401  (registers the tasks)
    from hatrl.agent import load_agent
    from hatrl.errors import ConfigError
    from hatrl.policies.mlsh import MLSHPolicy

    agent = load_agent(run)
    pol = agent.policy
    if not isinstance(pol, MLSHPolicy) or pol.obs_keys is None or "goal" not in pol.obs_keys:
        raise ConfigError(f"{run} is not an MLSH run on a task with a goal observation")
    env = gym.make(agent.cfg.task, **agent.cfg.env_kwargs)
    obs, _ = env.reset(seed=seed)
    states, state = [], pol.initial_state(1)
    for _ in range(steps):
        o = {k: np.asarray(v, np.float64)[None] for k, v in obs.items()}
        states.append(o)
        n = agent.obs_norm.normalize(o)
        with torch.no_grad():
            st = pol.act({k: torch.as_tensor(v, dtype=torch.float32) for k, v in n.items()}, state,
                         deterministic=True)
        state = st.state
        obs, _, term, trunc, _ = env.step(np.clip(st.actions.numpy()[0], agent.act_low, agent.act_high))
        if term or trunc:
            break
    env.close()
    thetas = np.linspace(-np.pi, np.pi, angles + 1)[:-1]
    kept = states[::every]
    probs = np.zeros((angles, pol.k))
    for i, th in enumerate(thetas):
        for o in kept:
            n = agent.obs_norm.normalize({**o, "goal": distance * np.array([[np.cos(th), np.sin(th)]])})
            x = torch.cat([torch.as_tensor(n[k], dtype=torch.float32) for k in pol.obs_keys], -1)
            with torch.no_grad():
                probs[i] += torch.softmax(pol.master(x), -1).numpy()[0]
        probs[i] /= len(kept)
    return thetas, probs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", metavar="RUN", help="MLSH run directories (with a checkpoint)")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--every", type=int, default=5)
    ap.add_argument("--angles", type=int, default=8)
    ap.add_argument("--distance", type=float, default=5.0)
    a = ap.parse_args(argv)
    from hatrl.errors import HatrlError

    for run in a.runs:
        try:
            thetas, probs = probe(run, a.steps, a.every, a.angles, a.distance)
        except HatrlError as e:
            print(f"mlsh_probe: {e}", file=sys.stderr)
            return 2
        k = probs.shape[1]
        print(f"{run}\n\n| goal angle | " + " | ".join(f"sub {j}" for j in range(k)) + " |\n|---|"
              + "---:|" * k)
        for th, p in zip(thetas, probs, strict=True):
            print(f"| {th:+.2f} | " + " | ".join(f"{q:.2f}" for q in p) + " |")
        spread = probs.max(0) - probs.min(0)
        print("| spread (max - min) | " + " | ".join(f"{s:.2f}" for s in spread) + " |\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
