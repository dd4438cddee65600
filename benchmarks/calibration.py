"""Which task constants let PPO learn the skills within the budget? Skill curves of flat PPO and HAT pretraining.

Each *candidate* is a source task with a set of constructor keywords (a calibration). Each (candidate, method,
seed) trains ``hatrl train`` with ``--eval-every``, so its run directory holds the **skill curve**: the
deterministic policy evaluated on 5 fresh episodes every ``--eval-every`` updates (``evals.jsonl``). The skill
is the task's own measure, never the return (a survival bonus makes a standing robot score well):

- ant: goals reached per 1000-step episode (``goals_reached`` at the episode's end);
- walker and cheetah: obstacles passed per episode (``obstacles_passed``: sloped planes, walls) and the
  distance (``x_position``).

Methods: ``flat`` (``--method gaussian`` at the experiments' initial std 0.5,
:data:`hatrl.paper.FLAT_LOG_STD_INIT`) and ``hat`` (HAT pretraining, default sizes, DR and UR on).
Runs are resumable: a run directory that holds a run is continued with ``--resume`` (a finished one no-ops), so
stopping this script and starting it again loses at most the updates since each run's last checkpoint.

    nohup python benchmarks/calibration.py --candidates ant-pybullet --methods flat,hat --seeds 0,1 \\
        --steps 1000000 --jobs 2 > runs/calibration.log 2>&1 &
    python benchmarks/calibration.py --summarize-only      # re-read every run, train nothing
    python benchmarks/calibration.py --gap --candidates ant-p3-zoo   # finished runs on their transfer task

Writes ``benchmarks/results/calibration.md`` (table: skill at fixed steps, mean and range over seeds),
``calibration.csv`` (every evaluation of every run) and ``calibration.png`` (skill curves, one panel per task);
``--gap`` writes ``calibration_gap.md``. A rewrite keeps the committed rows of runs not under ``--runs`` (the runs
are one machine's, git-ignored; the results are what the project keeps): to drop a run, delete its rows.
Everything from the results file's "## Findings" heading on is kept when it is rewritten.
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import json
import math
import os
import platform
import re
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
NAME = "calibration"
FINDINGS = "## Findings"

ANT = "hatrl/AntContinuousGoal-v0"
CHEETAH = "hatrl/HalfCheetahWall-v0"
TARGETS = {ANT: "hatrl/TransAntContinuousGoal-v0", "hatrl/WalkerTerrain-v0": "hatrl/WalkerHalfSlope-v0",
           "hatrl/HalfCheetahWall-v0": "hatrl/HalfCheetahTerrace-v0"}
"""Each source task's transfer task (the paper's pairs): the gap check evaluates a source-trained policy on it."""
GAP_EPISODES = 10
_ZOO_TASK = {"ctrl_cost_weight": 0.05, "healthy_z_range": [0.2, 10.0], "progress_reward_weight": 3.0}
_ZOO = {"task": ANT, "env_kwargs": _ZOO_TASK,
        "ppo": {"n_steps": 512, "minibatch_size": 32, "lr": 2e-5, "gamma": 0.98, "gae_lambda": 0.8, "clip_coef": 0.1,
                "max_grad_norm": 0.6, "vf_coef": 0.677},
        "flat": {"hidden": [256, 256], "activation": "relu", "log_std_init": -2.0},
        "hat": {"log_std_init": round(-2.0 + math.log(4.0) / 2, 3)}}

_PSTD = {**_ZOO["hat"], "state_dependent_std": False, "critic_hidden": [256, 256], "critic_activation": "relu"}
"""The composite with state-independent primitive stds and the flat policy's critic (the diagnosis' base)."""

_NORM_G1 = {**_PSTD, "gating_normalized": True, "gating_init_gain": 1.0}
"""Rescaled gates that start varying with (s, g): the composite behind findings items 9-12."""


def _norm_g1(task: str = ANT, hat_method: dict | None = None, ppo: dict | None = None, **extra: dict) -> dict:
    """A candidate with the :data:`_NORM_G1` composite on ``task`` (its own constants), the flat policy's PPO on
    the closed-form path (``ppo`` on top), and HAT's ``hat_method`` kwargs; ``extra``: more candidate keys."""
    c = {**_ZOO, "task": task, "env_kwargs": {}, "hat": _NORM_G1,
         "ppo": {**_ZOO["ppo"], "kernels": "numpy", **(ppo or {})}, **extra}
    if hat_method:
        c["hat_method"] = hat_method
    return c


_MLSH_PPO = {**_ZOO["ppo"], "kernels": "numpy"}
"""The standard scale's PPO of the MLSH pretraining (rl-zoo's Ant settings on the numpy kernels)."""

_MLSH_POLICY = {"activation": "relu", "hidden": [256, 256], "log_std_init": -2.0}
"""The standard scale's MLSH sub-policies (the flat policy's network and initial std)."""

_MLSH_METHOD = {"warmup_updates": 80, "joint_updates": 120, "master_entropy": 0.01}
"""The standard scale's MLSH schedule (``presets.toml``: ``[standard.method] mlsh``); a candidate's
``mlsh_method`` goes over it."""

CANDIDATE_KL_MAX = 2.0
"""DR's bound of every HAT candidate that does not name its own: the library default when they were defined (it is
10 since findings item 11), so that each candidate means what its runs were made with."""

_W2D_PPO = {"n_steps": 512, "minibatch_size": 32, "lr": 5.05e-5, "n_epochs": 20, "gamma": 0.99, "gae_lambda": 0.95,
            "clip_coef": 0.1, "max_grad_norm": 1.0, "vf_coef": 0.872, "ent_coef": 5.85e-4}
"""rl-baselines3-zoo's PPO for Walker2d (hyperparams/ppo.yml)."""

_HC_PPO = {"n_steps": 512, "minibatch_size": 64, "lr": 2.0633e-5, "n_epochs": 20, "gamma": 0.98, "gae_lambda": 0.92,
           "clip_coef": 0.1, "max_grad_norm": 0.8, "vf_coef": 0.58096, "ent_coef": 4.01762e-4}
"""rl-baselines3-zoo's PPO for HalfCheetah (hyperparams/ppo.yml; its policy is the ant's: 256x256 ReLU, log-std
-2, ``_ZOO["flat"]``)."""

_SB3_POLICY = {"hidden": [64, 64], "activation": "tanh", "log_std_init": 0.0}
"""SB3's default ``MlpPolicy`` for PPO (what the zoo's Walker2d entry uses, naming no ``policy_kwargs``)."""

_SB3_COMPOSITE = {"primitive_trunk": [64, 64], "gating_hidden": [64, 64], "activation": "tanh",
                  "critic_hidden": [64, 64], "critic_activation": "tanh", "state_dependent_std": False,
                  "gating_normalized": True, "gating_init_gain": 1.0, "log_std_init": round(math.log(4.0) / 2, 3)}
"""The composite at :data:`_SB3_POLICY`'s sizes and noise: 64x64 tanh primitive trunk, gating and critic; 8
primitives at log-std ln(4)/2 under gates of 1/2 make the composite's std 1, the flat policy's. Otherwise the ant's
calibrated composite (parameter stds, rescaled gates at gain 1)."""

# Removed from the registry: the candidates that set a composite option the library no longer has (the gates'
# gradient through the composite's mean only, the log-stds' through its std only, a gating temperature: removed
# after these measurements, docs/decisions/composite-options.md; DR's gradient through the primitives' means only,
# removed likewise, docs/decisions/hat-regularizers.md), which can no longer run. Their results stay in
# benchmarks/results/calibration.md: ant-zoo-hat-meangrad, ant-zoo-hat-meangrad-k4, ant-zoo-hat-norm-k4,
# ant-zoo-hat-norm-g1-k4, ant-zoo-hat-meangrad-k4-nodr, ant-zoo-hat-meangrad-k4-lr6e5, walker-w2d-sb3pol-ramp-lsstd,
# cheetah-zoo-hat-norm-g1-k4, ant-zoo-hat-norm-g1-kl10-lsstd, ant-zoo-hat-norm-g1-t025, walker-w2d-sb3pol-ramp-drmean,
# ant-zoo-hat-norm-g1-kl10-drmean, cheetah-zoo-hat-norm-g1-kl10-drmean.
CANDIDATES: dict[str, dict] = {
    "ant-v5costs": {"task": ANT, "env_kwargs": {}},
    "ant-pybullet": {"task": ANT, "env_kwargs": {"ctrl_cost_weight": 0.05, "healthy_z_range": [0.2, 10.0]}},
    "ant-pybullet-progress3": {"task": ANT, "env_kwargs": {"ctrl_cost_weight": 0.05, "healthy_z_range": [0.2, 10.0],
                                                           "progress_reward_weight": 3.0}},
    "ant-progress": {"task": ANT, "env_kwargs": {"ctrl_cost_weight": 0.05, "healthy_z_range": [0.2, 10.0],
                                                 "healthy_reward": 0.1}},
    "ant-p3-zoo": {"task": ANT, "env_kwargs": {"ctrl_cost_weight": 0.05, "healthy_z_range": [0.2, 10.0],
                                               "progress_reward_weight": 3.0},
                   "ppo": {"n_steps": 512, "minibatch_size": 32, "lr": 2e-5, "gamma": 0.98, "gae_lambda": 0.8,
                           "clip_coef": 0.1, "max_grad_norm": 0.6, "vf_coef": 0.677},
                   "flat": {"hidden": [256, 256], "activation": "relu", "log_std_init": -2.0},
                   # the composite's initial std the flat policy's, exp(-2): 8 primitives at w = 1/2 make a
                   # precision 4 / sigma^2, so each primitive starts at log-std -2 + ln(4) / 2
                   "hat": {"log_std_init": round(-2.0 + math.log(4.0) / 2, 3)}},
    # HAT-lag diagnosis on ant-p3-zoo's task and PPO (the flat runs are ant-p3-zoo's): without DR and UR
    "ant-p3-zoo-nodr": {**_ZOO, "hat_method": {"alpha": 0.0, "beta": 0.0}},
    # state-independent primitive stds (parameters, as the flat policy's), the flat policy's critic
    "ant-p3-zoo-pstd": {**_ZOO, "hat": _PSTD},
    # the same without DR and UR (MCP's pretraining): is it DR that holds the composite back?
    "ant-p3-zoo-pstd-nodr": {**_ZOO, "hat": _PSTD,
                             "hat_method": {"alpha": 0.0, "beta": 0.0}},
    # DR bounded at 0.25 nats per pair and dimension (2 per pair of 8-dim primitives) instead of 2.0 (16)
    "ant-p3-zoo-pstd-kl025": {**_ZOO, "hat": _PSTD,
                              "hat_method": {"kl_max": 0.25}},
    # gates starting near 1 (0.95): the composite's noise can no longer shrink by opening them, only through
    # the primitives' log-stds (the composite's initial std still exp(-2): log-std -2 + ln(8 * 0.95) / 2)
    "ant-p3-zoo-pstd-kl025-w095": {**_ZOO, "hat": {**_PSTD, "gating_init_weight": 0.95,
                                                    "log_std_init": round(-2.0 + math.log(8 * 0.95) / 2, 3)},
                                   "hat_method": {"kl_max": 0.25}},
    # the zoo's PPO on the ant as it is (Ant-v5's costs): does the ant need its reward recalibrated at all?
    "ant-v5costs-zoo": {**_ZOO, "env_kwargs": {}},
    # ant-p3-zoo-pstd on the engine's fast path (issue 16): the closed-form composite gradient and 8 envs of 64
    # steps (the same 512 per update); the learning check that the fast path learns no worse than the runs above
    "ant-p3-zoo-pstd-fast": {**_ZOO, "hat": _PSTD,
                             "ppo": {**_ZOO["ppo"], "n_steps": 64, "kernels": "numpy"}, "train": {"n_envs": 8}},
    # the same with minibatch 64 (half the gradient steps): faster still, if it learns no worse
    "ant-p3-zoo-pstd-fast-mb64": {**_ZOO, "hat": _PSTD,
                                  "ppo": {**_ZOO["ppo"], "n_steps": 64, "minibatch_size": 64, "kernels": "numpy"},
                                  "train": {"n_envs": 8}},
    # the gates rescaled to a fixed sum (gating_normalized): the exact gradient, and the gates mix the primitives
    # without setting the composite's sharpness (neither the saturation of the exact gradient nor the drift of
    # the mean-only one can change its noise)
    "ant-zoo-hat-norm": {**_ZOO, "env_kwargs": {}, "hat": {**_PSTD, "gating_normalized": True},
                         "ppo": {**_ZOO["ppo"], "kernels": "numpy"}},
    # the same with the gates starting to vary with (s, g) (gating_init_gain 1): the default start is symmetric
    # (every gate 0.5 and every primitive's mean ~0, so every primitive gets the same gradient and the gating none)
    "ant-zoo-hat-norm-g1": _norm_g1(ANT),
    # issue 16's learning check of the 8-env rollout (8 envs x 64 steps: the same 512 per update) on the policy that
    # learns the skill, the flat one, against ant-v5costs-zoo's 3 seeds of one env x 512
    "ant-v5costs-zoo-8env": {**_ZOO, "env_kwargs": {}, "ppo": {**_ZOO["ppo"], "n_steps": 64},
                             "train": {"n_envs": 8}},
    # the ant's calibrated PPO and flat policy on the other two pairs, their tasks as they are
    "walker-zoo": {**_ZOO, "task": "hatrl/WalkerTerrain-v0", "env_kwargs": {}},
    # rl-baselines3-zoo's PPO for Walker2d (hyperparams/ppo.yml: n_steps 512, batch 32, lr 5.05e-5, 20 epochs,
    # gamma 0.99, lambda 0.95, clip 0.1, max-grad-norm 1, vf 0.872, ent 5.85e-4), with the ant's 256x256 ReLU at
    # log-std -2 (not the zoo walker's policy: see walker-w2d-sb3pol below):
    # the ant's settings fall after ~150 steps on WalkerTerrain (flat runs only: the composite it named, with an
    # option since removed, never ran)
    "walker-zoo-w2d": {"task": "hatrl/WalkerTerrain-v0", "env_kwargs": {},
                       "ppo": _W2D_PPO,
                       "flat": _ZOO["flat"]},
    # the same PPO on Gymnasium's own Walker2d-v5 (flat ground): is WalkerTerrain harder to learn, or is it PPO?
    "walker2d-stock-w2d": {"task": "Walker2d-v5", "env_kwargs": {}, "ppo": _W2D_PPO, "flat": _ZOO["flat"]},
    # on Walker2d-v5 the same PPO walks (2049 return, 950 steps at 1M), on WalkerTerrain it falls at x ~ 3 m,
    # where the first slope begins. Gentler slopes (+-10 degrees instead of 15) and shorter planes
    # (1.5-3 m instead of 2-5, so that a walker at the stock one's ~1 m/s passes 3 in an episode)
    "walker-w2d-s10-short": {"task": "hatrl/WalkerTerrain-v0",
                             "env_kwargs": {"slope_range_deg": [-10.0, 10.0], "plane_length_range": [1.5, 3.0]},
                             "ppo": _W2D_PPO, "flat": _ZOO["flat"]},
    # it falls at x ~ 2-2.5 m there too; on flat ground WalkerTerrain's physics equal Walker2d-v5's step for step
    # (only the observation differs: the height above ground for z, the 11 terrain samples): does it learn there?
    "walker-w2d-flat": {"task": "hatrl/WalkerTerrain-v0", "env_kwargs": {"slope_range_deg": [0.0, 0.0]},
                        "ppo": _W2D_PPO, "flat": _ZOO["flat"]},
    # it does not (x ~ 2.5 m at 600k, where the stock walker walks): on flat ground the 11 terrain samples are 11
    # copies of minus the height, which the flat policy's first layer reads 12 times over. One sample instead:
    "walker-w2d-flat-look1": {"task": "hatrl/WalkerTerrain-v0",
                              "env_kwargs": {"slope_range_deg": [0.0, 0.0], "lookahead": [0.0]},
                              "ppo": _W2D_PPO, "flat": _ZOO["flat"]},
    # the terrain samples measured from the ground under the torso (0 on flat ground, the slope profile on slopes),
    # the same information without the copies of the height: on the walker's own slopes, and on the cheetah's walls
    "walker-w2d-ground": {"task": "hatrl/WalkerTerrain-v0", "env_kwargs": {"terrain_reference": "ground"},
                          "ppo": _W2D_PPO, "flat": _ZOO["flat"]},
    # it falls at the first slope (x ~ 2 m at 660k): the samples from the ground, on the gentler, shorter slopes
    "walker-w2d-ground-s10-short": {"task": "hatrl/WalkerTerrain-v0",
                                    "env_kwargs": {"terrain_reference": "ground", "slope_range_deg": [-10.0, 10.0],
                                                   "plane_length_range": [1.5, 3.0]},
                                    "ppo": _W2D_PPO, "flat": _ZOO["flat"]},
    # on a slope the 10 samples ahead are ~d * tan(slope), so once normalized they are 10 copies of the slope: the
    # first layer reads it ~10x over, as walker-w2d-flat read the height (it fell where walker-w2d-flat-look1
    # walked). Two samples from the ground, 0.5 and 1.5 m ahead: the slope ahead and whether it changes
    "walker-w2d-ground-look2": {"task": "hatrl/WalkerTerrain-v0",
                                "env_kwargs": {"terrain_reference": "ground", "lookahead": [0.5, 1.5]},
                                "ppo": _W2D_PPO, "flat": _ZOO["flat"]},
    # the cause, measured in walker-w2d-ground's normalizer at 660k: it falls on the flat start's last metre, so the
    # samples' running stds are 0.0001-0.12 m (0.0001-0.06 with walker-w2d-ground-s10-short); 0.5 m before a 15
    # degree slope they normalize to 3-3.7 on 8 inputs at once (7-10, at the clip, on the 10 degree slopes): the
    # first slope is an input far outside anything trained on. The samples as the task gives them (metres, within
    # +-0.6 on these slopes), the state normalized as before:
    "walker-w2d-ground-rawgoal": {"task": "hatrl/WalkerTerrain-v0", "env_kwargs": {"terrain_reference": "ground"},
                                  "ppo": {**_W2D_PPO, "norm_obs_keys": "state"}, "flat": _ZOO["flat"]},
    # walker-w2d-ground-flat again after the coplanar-contact fix of 2026-12-19 (findings item 19): its flat pieces
    # collided twice before, so it was not the stock walker's physics; now it is (tested), and its observation is
    # the stock one's in all but name: does it walk like walker2d-stock-w2d (8.8 m at 1M)?
    "walker-w2d-ground-flat-v2": {"task": "hatrl/WalkerTerrain-v0",
                                  "env_kwargs": {"terrain_reference": "ground", "slope_range_deg": [0.0, 0.0]},
                                  "ppo": _W2D_PPO, "flat": _ZOO["flat"]},
    # a terrain curriculum within each episode (Heess et al. 2017): the slopes grow from flat at the flat start's end
    # to the full +-15 degrees 10 m on, so the gait forms on gentle slopes; otherwise walker-zoo-w2d (the task's
    # default observation), which falls on the first steep slope
    "walker-w2d-ramp": {"task": "hatrl/WalkerTerrain-v0", "env_kwargs": {"slope_ramp": 10.0},
                        "ppo": _W2D_PPO, "flat": _ZOO["flat"]},
    # and on flat ground, the control of walker-w2d-flat-look1 (all samples 0 there): is one seed of that luck?
    "walker-w2d-ground-flat": {"task": "hatrl/WalkerTerrain-v0",
                               "env_kwargs": {"terrain_reference": "ground", "slope_range_deg": [0.0, 0.0]},
                               "ppo": _W2D_PPO, "flat": _ZOO["flat"]},
    # rl-baselines3-zoo's Walker2d entry sets no policy_kwargs, so its PPO runs SB3's default MlpPolicy: 64x64 tanh
    # networks (actor and critic apart), orthogonal init, log-std 0 (std 1), which are GaussianPolicy's defaults
    # (flat {}). Every walker candidate above took the zoo's Hopper/HalfCheetah policy instead (256x256 ReLU,
    # log-std -2: std 0.14, a seventh of the zoo walker's exploration noise). The zoo's walker as it is, on
    # WalkerTerrain and on Walker2d-v5 (the peer):
    "walker-w2d-sb3pol": {"task": "hatrl/WalkerTerrain-v0", "env_kwargs": {}, "ppo": _W2D_PPO, "flat": _SB3_POLICY},
    "walker2d-stock-w2d-sb3pol": {"task": "Walker2d-v5", "env_kwargs": {}, "ppo": _W2D_PPO, "flat": _SB3_POLICY},
    # the zoo walker walks Walker2d-v5 (~3000 return, 16-18 m from 665k) and falls on WalkerTerrain's first slopes
    # (x 3.5-4.8 m): the same policy with the slopes ramped in over 10 m, with +-10 degree slopes, and on flat
    # ground with the task's own observation (the control: does it walk like the stock walker there?)
    "walker-w2d-sb3pol-ramp": {"task": "hatrl/WalkerTerrain-v0", "env_kwargs": {"slope_ramp": 10.0},
                               "ppo": _W2D_PPO, "flat": _SB3_POLICY, "hat_ppo": {"kernels": "numpy"},
                               "hat": _SB3_COMPOSITE, "hat_method": {"kl_max": 10.0}},
    # HAT there without DR and UR (the composite alone, MCP's pretraining): do the regularizers slow it, as DR did
    # the cheetah's at bound 2 (findings item 10), or the composite itself?
    "walker-w2d-sb3pol-ramp-nodr": {"task": "hatrl/WalkerTerrain-v0", "env_kwargs": {"slope_ramp": 10.0},
                                    "ppo": _W2D_PPO, "flat": _SB3_POLICY, "hat_ppo": {"kernels": "numpy"},
                                    "hat": _SB3_COMPOSITE, "hat_method": {"alpha": 0.0, "beta": 0.0}},
    # HAT there with the ant's composite networks (256x256 ReLU trunk, gating and critic) at the same initial noise
    "walker-w2d-sb3pol-ramp-hat256": {"task": "hatrl/WalkerTerrain-v0", "env_kwargs": {"slope_ramp": 10.0},
                                      "ppo": _W2D_PPO, "flat": _SB3_POLICY, "hat_ppo": {"kernels": "numpy"},
                                      "hat": {**_NORM_G1, "log_std_init": _SB3_COMPOSITE["log_std_init"]},
                                      "hat_method": {"kl_max": 10.0}},
    # the composite without DR and UR with 1 primitive: does it sharpen (lose its noise) as fast as the flat policy,
    # which the 8-primitive composite does at about half the rate over the first 200k steps (findings item 21)? One
    # primitive under a gate of 1/2 has the sum k/2 = 1/2, so its log-std starts at -ln(2)/2 for a composite std 1
    "walker-w2d-sb3pol-ramp-nodr-k1": {"task": "hatrl/WalkerTerrain-v0", "env_kwargs": {"slope_ramp": 10.0},
                                       "ppo": _W2D_PPO, "flat": _SB3_POLICY, "hat_ppo": {"kernels": "numpy"},
                                       "hat": {**_SB3_COMPOSITE, "n_primitives": 1,
                                               "log_std_init": round(-math.log(2.0) / 2, 3)},
                                       "hat_method": {"alpha": 0.0, "beta": 0.0}},
    "walker-w2d-sb3pol-s10": {"task": "hatrl/WalkerTerrain-v0", "env_kwargs": {"slope_range_deg": [-10.0, 10.0]},
                              "ppo": _W2D_PPO, "flat": _SB3_POLICY},
    "walker-w2d-sb3pol-flat": {"task": "hatrl/WalkerTerrain-v0", "env_kwargs": {"slope_range_deg": [0.0, 0.0]},
                               "ppo": _W2D_PPO, "flat": _SB3_POLICY},
    "cheetah-zoo-ground": {**_ZOO, "task": CHEETAH, "env_kwargs": {"terrain_reference": "ground"}},
    # the walker's normalizer flaw on the cheetah: its 16 samples are 0 on the flat stretches between walls (from the
    # ground), so a wall ahead normalizes far beyond anything trained on until the cheetah crosses walls often
    "cheetah-zoo-rawgoal": {**_ZOO, "task": CHEETAH, "env_kwargs": {"terrain_reference": "ground"},
                            "ppo": {**_ZOO["ppo"], "norm_obs_keys": "state"}},
    "cheetah-zoo": {**_ZOO, "task": "hatrl/HalfCheetahWall-v0", "env_kwargs": {}},
    # the walls grown from bumps over the first 20 m (wall_ramp, the walker's slope_ramp for the cheetah): a seed
    # that stands at the first full wall (items 14-17) meets bumps it can run over first; its evaluations count the
    # low walls too, so its final policy is judged on the task without the ramp (hatrl evaluate RUN --task ...)
    "cheetah-zoo-ramp20": {**_ZOO, "task": "hatrl/HalfCheetahWall-v0", "env_kwargs": {"wall_ramp": 20.0}},
    # the ant's PPO on the cheetah learns on seed 0 (10.8 walls at 1M) and stands on seeds 1 and 2 (findings item
    # 15); rl-baselines3-zoo's own HalfCheetah PPO (minibatch 64, 20 epochs, lambda 0.92, ...; the same policy):
    "cheetah-zoo-hc": {**_ZOO, "task": CHEETAH, "env_kwargs": {}, "ppo": _HC_PPO},
    # the composite on the cheetah: its task information is the terrain ahead (16 heights), which the gating reads
    # and the primitives do not, so it must time its jumps through the gates as the ant steers through them;
    # the exact gradient as it is, and the rescaled gates that start varying with (s, g)
    "cheetah-zoo-hat": {**_ZOO, "task": "hatrl/HalfCheetahWall-v0", "env_kwargs": {}, "hat": _PSTD,
                        "ppo": {**_ZOO["ppo"], "kernels": "numpy"}},
    "cheetah-zoo-hat-norm-g1": _norm_g1(CHEETAH),
    # is it the averaging of diverse primitives (findings item 8)? No DR (no push apart)
    "cheetah-zoo-hat-norm-g1-nodr": _norm_g1(CHEETAH, {"alpha": 0.0, "beta": 0.0}),
    # issue 16's learning check on the composite that learns its skill: 8 envs x 64 steps (the same 512 per update)
    "cheetah-zoo-hat-norm-g1-nodr-8env": _norm_g1(CHEETAH, {"alpha": 0.0, "beta": 0.0}, {"n_steps": 64},
                                                  train={"n_envs": 8}),
    # DR's bound (findings item 11): the bound is an attractor in nats per dimension, so as PPO shrinks the stds
    # it holds the primitives' means ever closer (2 nats = 2 std apart); without DR they settle ~13 nats apart
    "cheetah-zoo-hat-norm-g1-kl10": _norm_g1(CHEETAH, {"kl_max": 10.0}),
    "cheetah-zoo-hat-norm-g1-a001": _norm_g1(CHEETAH, {"alpha": 0.001}),
    # DR's weight at bound 10 (findings item 11: bound 10 at alpha 0.01 took off on one cheetah seed of three)
    "cheetah-zoo-hat-norm-g1-kl10-a001": _norm_g1(CHEETAH, {"kl_max": 10.0, "alpha": 0.001}),
    "ant-zoo-hat-norm-g1-nodr": _norm_g1(ANT, {"alpha": 0.0, "beta": 0.0}),
    "ant-zoo-hat-norm-g1-kl10": _norm_g1(ANT, {"kl_max": 10.0}),
    # the cheetah's better DR weight at bound 10 (findings item 14) on the ant, before it can be HAT's default
    "ant-zoo-hat-norm-g1-kl10-a001": _norm_g1(ANT, {"kl_max": 10.0, "alpha": 0.001}),
    "walker-default": {"task": "hatrl/WalkerTerrain-v0", "env_kwargs": {}},
    "cheetah-default": {"task": "hatrl/HalfCheetahWall-v0", "env_kwargs": {}},
    # MLSH's standard pretraining stands on the ant (pretrained/ant/seed1/mlsh: 0.0 goals at 2M, its master near
    # uniform: entropy 1.34 -> 1.06 of ln 4 in each 200-update life, approx-KL ~1e-3 per update; the diagnosis:
    # benchmarks/results/mlsh_diagnosis.md). openai/mlsh steps its master with Adam at 0.01 against 3e-5 for the
    # sub-policies; ours gave the master the sub-policies' 2e-5. The base is the standard scale's MLSH run exactly.
    "ant-mlsh": {"task": ANT, "env_kwargs": {}, "ppo": _MLSH_PPO, "mlsh": _MLSH_POLICY},
    "ant-mlsh-master3e-4": {"task": ANT, "env_kwargs": {}, "ppo": {**_MLSH_PPO, "group_lr": {"master": 3e-4}},
                            "mlsh": _MLSH_POLICY},
    "ant-mlsh-master1e-3": {"task": ANT, "env_kwargs": {}, "ppo": {**_MLSH_PPO, "group_lr": {"master": 1e-3}},
                            "mlsh": _MLSH_POLICY},
    # and the master never reset (one 4000-update life: a deviation from MLSH, whose reset marks a new task
    # drawn; here every episode draws from the same distribution), the sub-policies trained in every update
    "ant-mlsh-master1e-3-noreset": {"task": ANT, "env_kwargs": {}, "ppo": {**_MLSH_PPO, "group_lr": {"master": 1e-3}},
                                    "mlsh": _MLSH_POLICY, "mlsh_method": {"warmup_updates": 0, "joint_updates": 4000}},
    # MLSH's own shape of a life at the fast master: a short warmup (20 of 200 updates), the sub-policies trained in 90%
    "ant-mlsh-master1e-3-w20": {"task": ANT, "env_kwargs": {}, "ppo": {**_MLSH_PPO, "group_lr": {"master": 1e-3}},
                                "mlsh": _MLSH_POLICY, "mlsh_method": {"warmup_updates": 20, "joint_updates": 180}},
    # Never reset at 1e-3 the master collapsed (entropy ~1e-5 from ~340k env steps, one sub-policy for every goal:
    # calibration.md item 24), so the sub-policy that got all the data stood, goal-blind. Against the collapse and
    # the tie of k identical sub-policies: a slower master (3e-4) with 3x the entropy bonus, started at choices
    # that differ from state to state (master_init_gain 1), never reset, at MLSH's macro-level 0.99 / 0.98
    # (macro_gamma, macro_lambda: the master's credit reaches ~50 decisions instead of ~3).
    "ant-mlsh-steer": {"task": ANT, "env_kwargs": {}, "ppo": {**_MLSH_PPO, "group_lr": {"master": 3e-4}},
                       "mlsh": {**_MLSH_POLICY, "master_init_gain": 1.0},
                       "mlsh_method": {"warmup_updates": 0, "joint_updates": 4000, "master_entropy": 0.03,
                                       "macro_gamma": 0.99, "macro_lambda": 0.98}},
    # the same with MLSH's own Ant sub-policy count (its README: --num_subs 2): each gets half the data
    "ant-mlsh-steer-k2": {"task": ANT, "env_kwargs": {}, "ppo": {**_MLSH_PPO, "group_lr": {"master": 3e-4}},
                          "mlsh": {**_MLSH_POLICY, "master_init_gain": 1.0, "n_subpolicies": 2},
                          "mlsh_method": {"warmup_updates": 0, "joint_updates": 4000, "master_entropy": 0.03,
                                          "macro_gamma": 0.99, "macro_lambda": 0.98}},
}
"""The calibrations tried, by name: the task and its constructor keywords (the rest are the class defaults).
``ant-v5costs``: today's ant (Gymnasium Ant-v5's costs). ``ant-pybullet``: the control cost and the healthy
range of PyBullet's locomotion tasks, which the paper used (``WalkerBaseBulletEnv``: stall torque
0.1·mean(a²), i.e. 0.0125·Σa² for 8 joints, plus an electricity cost; alive while the torso is above its
lowest height, no upper bound) in MuJoCo's units: 0.05·Σa², a tenth of Ant-v5's, and no termination for a
jump. ``ant-pybullet-progress3``: the same with progress towards the goal weighted 3x against survival.
``ant-progress``: the same with a survival bonus of 0.1 instead of 1 per step, so that standing still earns little
and progress towards the goal dominates the return (the goal-reaching ants of hierarchical RL, e.g. HIRO's, earn
no survival bonus at all). ``ant-p3-zoo``: ``ant-pybullet-progress3`` with the PPO settings that
rl-baselines3-zoo tuned for Ant (lr 2e-5, 512 steps per update, minibatch 32, gamma 0.98, lambda 0.8, clip 0.1;
flat policy 256x256 ReLU, initial std exp(-2)): the default PPO's policy std collapses on the ant (entropy 5.8 ->
-4 in 700k steps) while approx-KL per update climbs past 0.1.

A candidate may also set ``ppo`` (PPO flags, every method), ``train`` (other ``hatrl train`` flags, e.g.
``n_envs``), ``flat`` (the flat policy's kwargs) and ``hat`` (the composite's) and ``hat_method`` (HAT's
``--method-kwargs``: alpha, beta, kl_max, ...) and ``hat_ppo`` (PPO flags of HAT's runs only, e.g. the composite's
``kernels``, so that adding HAT to a candidate leaves its flat runs' configs as they were)."""

METHODS = {"flat": ("gaussian", "flat"), "hat": ("hat", None), "mlsh": ("mlsh", "mlsh")}
"""Method key -> (``--method``, policy-kwargs preset): ``flat`` starts at the composite's initial std 0.5; ``mlsh``
takes the candidate's ``mlsh`` policy kwargs and ``mlsh_method`` over :data:`_MLSH_METHOD` (an MLSH candidate
names them; the others have no MLSH run)."""


def skill_keys(task: str) -> tuple[str, str | None]:
    """(the skill measure, a second measure) in ``info_at_end_mean`` for ``task``."""
    return ("goals_reached", None) if "Ant" in task else ("obstacles_passed", "x_position")


def run_dir(runs: Path, cand: str, method: str, seed: int) -> Path:
    return runs / cand / method / f"seed{seed}"


def train_cmd(cand: str, method: str, seed: int, steps: int, eval_every: int, out: Path) -> list[str]:
    from hatrl.paper import FLAT_LOG_STD_INIT

    c = CANDIDATES[cand]
    m, preset = METHODS[method]
    policy = ({"log_std_init": FLAT_LOG_STD_INIT, **c.get("flat", {})} if preset == "flat"
              else c["mlsh"] if preset == "mlsh" else c.get("hat", {}))
    hat_ppo = c.get("hat_ppo", {}) if preset is None else {}
    ppo = [a for k, v in {**c.get("ppo", {}), **hat_ppo, **c.get("train", {})}.items()
           for a in (f"--{k.replace('_', '-')}", json.dumps(v) if isinstance(v, dict) else str(v))]
    # evaluations every eval_every updates of the default 2048 steps, whatever the candidate's rollout length
    rollout = int(c.get("ppo", {}).get("n_steps", 2048)) * int(c.get("train", {}).get("n_envs", 1))
    every = max(1, eval_every * 2048 // rollout)
    if preset == "mlsh":
        ppo += ["--method-kwargs", json.dumps({**_MLSH_METHOD, **c.get("mlsh_method", {})})]
    elif preset != "flat":
        # the candidates were defined when DR's default bound was 2 nats: they keep it unless they name theirs
        kwargs = {"kl_max": CANDIDATE_KL_MAX, **c.get("hat_method", {})}
        ppo += ["--method-kwargs", json.dumps(kwargs)]
    cmd = [sys.executable, "-m", "hatrl.cli", "train", "--task", c["task"], "--method", m, "--steps", str(steps),
           "--seed", str(seed), "--env-kwargs", json.dumps(c["env_kwargs"]), "--policy-kwargs", json.dumps(policy),
           "--eval-every", str(every), "--eval-episodes", "5", "--tensorboard", "false", "--quiet",
           "--preset", "standard-v1", *ppo, "--out", str(out)]  # the version the candidates were made on
    if (out / "config.json").exists():
        cmd.append("--resume")
    return cmd


def run_one(cand: str, method: str, seed: int, steps: int, eval_every: int, runs: Path) -> str:
    out = run_dir(runs, cand, method, seed)
    out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    log = out.parent / f"seed{seed}.log"
    with open(log, "a") as fh:
        rc = subprocess.run(train_cmd(cand, method, seed, steps, eval_every, out), stdout=fh, stderr=fh,
                            env={**os.environ, "OMP_NUM_THREADS": "1"}).returncode
    return f"{cand}/{method}/seed{seed}: exit {rc} after {time.time() - t0:.0f} s (log {log})"


def read_evals(runs: Path) -> list[dict]:
    """Every evaluation of every run under ``runs``: candidate, method, seed, env_steps, skill, second, return."""
    rows = []
    for f in sorted(runs.glob("*/*/seed*/evals.jsonl")):
        cand, method, seed = f.parent.parent.parent.name, f.parent.parent.name, int(f.parent.name[4:])
        cfg = json.loads((f.parent / "config.json").read_text())["config"]
        key, second = skill_keys(cfg["task"])
        for ln in f.read_text().splitlines():
            e = json.loads(ln)
            info = e["info_at_end_mean"]
            rows.append({"candidate": cand, "method": method, "seed": seed, "task": cfg["task"],
                         "env_steps": e["env_steps"], "skill": info.get(key, float("nan")),
                         "second": info.get(second, float("nan")) if second else float("nan"),
                         "return": e["return_mean"], "length": e["length_mean"],
                         **{k: v for k, v in e["reward_terms_mean"].items()}})
    return rows


def _at(rows: list[dict], steps: int) -> float:
    """A run's skill at the last evaluation at or before ``steps`` (NaN if it has not got there)."""
    got = [r for r in rows if r["env_steps"] <= steps]
    return got[-1]["skill"] if got and rows[-1]["env_steps"] >= steps * 0.98 else float("nan")


def _committed_rows(present: set[tuple[str, str, int]]) -> list[dict]:
    """The rows of the committed ``calibration.csv`` whose run (candidate, method, seed) is not in ``present``:
    runs made on another machine (or since deleted), which a rewrite of the results keeps."""
    f = RESULTS / f"{NAME}.csv"
    if not f.exists():
        return []
    text = {"candidate", "method", "task"}
    with open(f, newline="") as fh:
        rows = [{k: (v if k in text else int(v) if k in ("seed", "env_steps") else float(v) if v else float("nan"))
                 for k, v in r.items() if v != ""} for r in csv.DictReader(fh)]  # "": a term the task lacks
    return [r for r in rows if (r["candidate"], r["method"], r["seed"]) not in present]


def summarize(runs: Path, marks: list[int]) -> str:
    """Rewrite the results (table, CSV, plot) from every run under ``runs`` and, for runs not there, the rows of
    the committed CSV, so that no run's curve is lost when its directory is gone (runs live in a git-ignored
    folder of one machine; the results file is what is committed)."""
    rows = read_evals(runs)
    kept = _committed_rows({(r["candidate"], r["method"], r["seed"]) for r in rows})
    n_kept = len({(r["candidate"], r["method"], r["seed"]) for r in kept})
    rows += kept
    rows.sort(key=lambda r: (r["candidate"], r["method"], r["seed"], r["env_steps"]))
    RESULTS.mkdir(exist_ok=True)
    cols = sorted({k for r in rows for k in r}, key=lambda k: (k.startswith("reward_"), k))
    with open(RESULTS / f"{NAME}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    groups: dict[tuple[str, str], dict[int, list[dict]]] = {}
    for r in rows:
        groups.setdefault((r["candidate"], r["method"]), {}).setdefault(r["seed"], []).append(r)
    from hatrl.runs import cpu_name

    cpu = cpu_name()
    head = " | ".join(f"skill @ {m / 1e6:g}M" for m in marks)
    lines = [
        "# Calibration: skill curves of flat PPO and HAT pretraining", "",
        f"`python benchmarks/calibration.py --summarize-only` over `{_shown(runs)}`; {cpu}, Python "
        f"{platform.python_version()}; {dt.date.today().isoformat()}"
        + (f"; with the committed rows of {n_kept} runs not there (made earlier, possibly on other machines: "
           "`calibration.csv` keeps them; delete a run's rows there to drop it)" if n_kept else "") + ".", "",
        "Skill = the deterministic policy's own task measure, mean over 5 evaluation episodes (seeded 0) at the "
        "last evaluation at or before the given env steps: goals reached per 1000-step episode (ant), obstacles "
        "passed (walker: sloped planes; cheetah: walls). Each cell: mean over seeds [min, max], then the seeds. "
        "Last: the final evaluation's skill, return, length and reward terms (mean over seeds).", "",
        f"| candidate | method | seeds | {head} | last: steps, skill, return, length | reward terms (last) |",
        "|---|---|---:|" + "---:|" * len(marks) + "---|---|",
    ]
    for (cand, method), seeds in sorted(groups.items()):
        cells = []
        for m in marks:
            v = [_at(rs, m) for rs in seeds.values()]
            v = [x for x in v if not np.isnan(x)]
            cells.append(f"{np.mean(v):.2f} [{min(v):.2f}, {max(v):.2f}] (n={len(v)})" if v else "–")
        last = [rs[-1] for rs in seeds.values()]
        terms = sorted(k for k in last[0] if k.startswith("reward_"))
        tt = ", ".join(f"{k[7:]} {np.mean([r.get(k, np.nan) for r in last]):.0f}" for k in terms)
        lines.append(f"| {cand} | {method} | {len(seeds)} | " + " | ".join(cells) + " | "
                     f"{min(r['env_steps'] for r in last) / 1e6:.2f}M, "
                     f"{np.mean([r['skill'] for r in last]):.2f}, {np.mean([r['return'] for r in last]):.0f}, "
                     f"{np.mean([r['length'] for r in last]):.0f} | {tt} |")
    lines += ["", "Candidates (task keywords; PPO and flat-policy settings where not the defaults):", ""]
    lines += [f"- `{k}`: {CANDIDATES[k]['task']} {json.dumps(CANDIDATES[k]['env_kwargs'])}"
              + (f"; PPO {json.dumps(CANDIDATES[k]['ppo'])}" if "ppo" in CANDIDATES[k] else "")
              + (f"; flat {json.dumps(CANDIDATES[k]['flat'])}" if "flat" in CANDIDATES[k] else "")
              + (f"; HAT {json.dumps(CANDIDATES[k]['hat'])}" if "hat" in CANDIDATES[k] else "")
              + (f"; HAT method {json.dumps(CANDIDATES[k]['hat_method'])}" if "hat_method" in CANDIDATES[k] else "")
              for k in sorted({c for c, _ in groups}) if k in CANDIDATES]
    lines += ["", f"![skill curves]({NAME}.png)", ""]
    _plot(groups)
    text = "\n".join(lines)
    f = RESULTS / f"{NAME}.md"
    old = f.read_text() if f.exists() else ""
    keep = old[old.index(FINDINGS):] if FINDINGS in old else ""
    f.write_text(text + "\n" + keep)
    return text


def _row_key(line: str) -> tuple[str, ...] | None:
    """(candidate, method, seed) of a results table's row, None for any other line."""
    cells = [c.strip() for c in line.strip().strip("|").split("|")]
    return tuple(cells[:3]) if line.startswith("| ") and len(cells) > 3 and cells[2].isdigit() else None


def _write_table(f: Path, lines: list[str]) -> str:
    """Write ``lines`` (a heading, text and one table whose rows start with candidate | method | seed) to ``f``,
    keeping the rows of the file already there whose run was not measured again: each ``--gap``, ``--steering``
    or ``--walk`` measures the runs of the candidates it is given (on this machine), and the others' rows are
    results too. A row measured again replaces the old one in place; new rows follow the old ones."""
    new = {k: ln for ln in lines if (k := _row_key(ln))}
    old = [ln for ln in (f.read_text().splitlines() if f.exists() else []) if _row_key(ln)]
    rows = [new.pop(k, ln) for ln in old for k in [_row_key(ln)]] + list(new.values())
    head = [ln for ln in lines if not _row_key(ln)]
    text = "\n".join(head + rows) + "\n"
    f.write_text(text)
    return text


def _shown(path: Path) -> str:
    """``path`` relative to the repository when inside it (what a reader of the results file can find)."""
    try:
        return str(path.resolve().relative_to(HERE.parent))
    except ValueError:
        return str(path)


def _plot(groups: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted({rs[0]["task"] for seeds in groups.values() for rs in seeds.values()})
    fig, axes = plt.subplots(1, len(tasks), figsize=(5.5 * len(tasks), 4), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        for (cand, method), seeds in sorted(groups.items()):
            if next(iter(seeds.values()))[0]["task"] != task:
                continue
            line = None
            for rs in seeds.values():
                x = [r["env_steps"] / 1e6 for r in rs]
                y = [r["skill"] for r in rs]
                line = ax.plot(x, y, alpha=0.8, lw=1.2, ls="-" if method == "flat" else "--",
                               color=line[0].get_color() if line else None,
                               label=None if line else f"{cand} {method}")
        ax.set_title(task.split("/")[-1])
        ax.set_xlabel("env steps (M)")
        ax.set_ylabel(skill_keys(task)[0].replace("_", " ") + " per episode")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(RESULTS / f"{NAME}.png", dpi=110)
    plt.close(fig)


def transfer_gap(runs: Path, cands: list[str]) -> str:
    """The transfer gap: every finished run's final deterministic policy, ``GAP_EPISODES`` episodes on its source
    task and on its transfer task (:data:`TARGETS`, the candidate's keywords), with ``hatrl evaluate`` (its
    ``eval.json`` / ``eval-<Task>.json``, reused when already written for the run's last checkpoint). Writes
    ``calibration_gap.md``; the issue asks that the source-trained policy do clearly worse on the target."""
    lines = ["# Transfer gap: source-trained policies on their transfer task", "",
             f"`python benchmarks/calibration.py --gap --candidates ...`: the final deterministic policy of each run, "
             f"{GAP_EPISODES} episodes (seeds 0-{GAP_EPISODES - 1}) on the source task and on the transfer task, "
             "with the candidate's task keywords. Skill as in `calibration.md`.", "",
             "| candidate | method | seed | env steps | source task | skill on source | transfer task | "
             "skill on transfer | return source / transfer |", "|---|---|---:|---:|---|---:|---|---:|---|"]
    for cand in cands:
        c = CANDIDATES[cand]
        for d in sorted((runs / cand).glob("*/seed*")):
            if not (d / "checkpoint.pt").exists():
                continue
            key, _ = skill_keys(c["task"])
            if not _same_spaces(c["task"], TARGETS[c["task"]]):
                lines.append(f"| {cand} | {d.parent.name} | {d.name[4:]} | – | {c['task'].split('/')[-1]} | – | "
                             f"{TARGETS[c['task']].split('/')[-1]} | – (other observation space: the policy "
                             "cannot act there without a transfer) | – |")
                continue
            res = []
            for task in (c["task"], TARGETS[c["task"]]):
                name = "eval.json" if task == c["task"] else f"eval-{task.split('/')[-1]}.json"
                f = d / name
                fresh = f.exists() and f.stat().st_mtime >= (d / "checkpoint.pt").stat().st_mtime
                if not fresh or json.loads(f.read_text()).get("episodes") != GAP_EPISODES:
                    cmd = [sys.executable, "-m", "hatrl.cli", "evaluate", str(d), "--episodes", str(GAP_EPISODES)]
                    if task != c["task"]:
                        cmd += ["--task", task, "--env-kwargs", json.dumps(c["env_kwargs"])]
                    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL,
                                   env={**os.environ, "OMP_NUM_THREADS": "1"})
                res.append(json.loads(f.read_text()))
            src, tgt = res
            steps = src.get("env_steps_trained", "?")
            lines.append(f"| {cand} | {d.parent.name} | {d.name[4:]} | {steps} | {c['task'].split('/')[-1]} | "
                         f"{_end(src, key):.2f} | {TARGETS[c['task']].split('/')[-1]} | {_end(tgt, key):.2f} | "
                         f"{src['return_mean']:.0f} / {tgt['return_mean']:.0f} |")
    return _write_table(RESULTS / f"{NAME}_gap.md", lines)


STEER_DIRECTIONS = 8
STEER_STEPS = 300


def steering(runs: Path, cands: list[str]) -> str:
    """Does the deterministic policy's action depend on where the goal is? For every finished ant run: the states
    of one ``STEER_STEPS``-step episode of its final policy (evaluation seed 0), each with the goal replaced by
    ``STEER_DIRECTIONS`` goals 5 m away in evenly spread world directions. Steering = the action's std across
    the directions (rms over the action dimensions, mean over the states) over the action's rms: 0 for a policy
    that ignores the goal. A composite steers only through its gates (its primitives read the state alone), so
    for it also the gates' mean and their std across the directions. Writes ``calibration_steering.md``."""
    import torch

    lines = ["# Steering: does the action depend on the goal?", "",
             f"`python benchmarks/calibration.py --steering --candidates ...`: the states of one {STEER_STEPS}-step "
             f"episode of each run's final deterministic policy, each with {STEER_DIRECTIONS} goals 5 m away in "
             "evenly spread directions. Steering = std of the action across the goal directions / rms action (0: "
             "the policy ignores the goal). Gates: their mean, and their std across the directions.", "",
             "A composite's rms primitive action: the rms of its primitives' own means (clipped to the action "
             "box) on the same states; well above its rms action, the weighted mean averages the primitives "
             "out. Other tasks than the ant (no goal directions to try): the action sizes only, on the episode's own "
             "observations.", "",
             "| candidate | method | seed | env steps | steering | rms action | rms primitive action | gates mean | "
             "gates std across goals |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    angles = np.linspace(0.0, 2.0 * np.pi, STEER_DIRECTIONS, endpoint=False)
    ring = 5.0 * np.stack([np.cos(angles), np.sin(angles)], axis=-1)  # [D, 2]
    for cand in cands:
        ant = CANDIDATES[cand]["task"] == ANT  # elsewhere: the sizes of the actions only, on the episode's own goals
        for d in sorted((runs / cand).glob("*/seed*")):
            if not (d / "checkpoint.pt").exists():
                continue
            engine, envs, st = _load_final(d)
            states: list[np.ndarray] = []
            goals: list[np.ndarray] = []
            raw, _ = envs.reset(seed=0)
            with torch.no_grad():
                for _ in range(STEER_STEPS):
                    states.append(raw["state"][0].copy())
                    goals.append(raw["goal"][0].copy())
                    o = {k: torch.from_numpy(v) for k, v in engine.obs_norm.normalize(raw).items()}
                    raw, _, term, trunc, _ = envs.step(engine.policy.act(o, {}, deterministic=True).actions.numpy())
                    if term[0] or trunc[0]:
                        break
                n_dirs = STEER_DIRECTIONS if ant else 1
                s = np.repeat(np.stack(states), n_dirs, axis=0)  # [T * D, S]
                g = np.tile(ring, (len(states), 1)) if ant else np.stack(goals)
                o = {k: torch.from_numpy(v) for k, v in engine.obs_norm.normalize({"state": s, "goal": g}).items()}
                step = engine.policy.act(o, {}, deterministic=True)
            act = step.actions.numpy().reshape(len(states), n_dirs, -1)
            steer = float(np.sqrt(act.var(axis=1).mean(axis=-1)).mean() / np.sqrt((act ** 2).mean()))
            prim = "–"
            if hasattr(engine.policy, "primitive_params"):  # each primitive's own action: the composite's
                with torch.no_grad():  # is a weighted mean of these
                    mu, _ = engine.policy.primitive_params(o["state"].float())
                prim = f"{float(np.sqrt((np.clip(mu.numpy(), -1, 1) ** 2).mean())):.3f}"
            w = step.extras.get("weights")
            gates = ("–", "–") if w is None else (
                f"{float(w.mean()):.3f}",
                f"{float(w.numpy().reshape(len(states), n_dirs, -1).std(axis=1).mean()):.3f}" if ant else "–")
            envs.close()
            steer_cell = f"{steer:.3f}" if ant else "–"
            lines.append(f"| {cand} | {d.parent.name} | {d.name[4:]} | {st['counters']['env_steps']} | "
                         f"{steer_cell} | {float(np.sqrt((act ** 2).mean())):.3f} | {prim} | {gates[0]} | {gates[1]} |")
    return _write_table(RESULTS / f"{NAME}_steering.md", lines)


def _load_final(d: Path) -> tuple[Any, Any, dict]:
    """``(engine, envs, engine state)`` of run ``d``'s last checkpoint: one sync env, policy and normalizer
    loaded."""
    from hatrl.runs import load_checkpoint, read_config
    from hatrl.train import build

    cfg, st = read_config(d), load_checkpoint(d)["engine"]
    engine, envs = build(cfg, n_envs=1, vector="sync")
    engine.policy.load_state_dict(st["policy"])
    engine.obs_norm.load_state_dict(st["obs_norm"])
    return engine, envs, st


WALK_STEPS = 500
WALK_SEEDS = (0, 1, 2)


def walking(runs: Path, cands: list[str]) -> str:
    """How far each run's final deterministic policy moves its robot in ``WALK_STEPS`` steps from
    ``reset(seed)`` for ``WALK_SEEDS`` (the ant: the torso's planar displacement; the others: along x), and for a
    composite also each primitive alone (its own mean, clipped to the action box, as the action): do the
    primitives hold a gait that the composite does not use? Writes ``calibration_walk.md``. One torch thread, as
    in training: a multi-threaded matmul rounds differently, and 500 steps of a chaotic gait amplify that into
    metres."""
    import torch

    torch.set_num_threads(1)

    lines = ["# Walking: the composite, and each of its primitives alone", "",
             f"`python benchmarks/calibration.py --walk --candidates ...`: each run's final deterministic policy, "
             f"{WALK_STEPS} steps from `reset(seed)` for seeds {', '.join(map(str, WALK_SEEDS))} (the episode "
             "ends early if the robot falls): distance moved (the ant: the torso's planar displacement; the "
             "cheetah and the walker: along x), mean over the seeds, and the rms action of the last step. For a "
             "composite also each primitive alone: its own mean, clipped to the action box, as the action.", "",
             "| candidate | method | seed | env steps | policy: distance (m), steps, rms action | "
             "primitives alone: distance (m) each | best primitive / policy |",
             "|---|---|---:|---:|---|---|---:|"]
    for cand in cands:
        ant = CANDIDATES[cand]["task"] == ANT
        for d in sorted((runs / cand).glob("*/seed*")):
            if not (d / "checkpoint.pt").exists():
                continue
            engine, envs, st = _load_final(d)
            base = envs.envs[0].unwrapped
            pol = engine.policy
            who: list[int | None] = [None] + (list(range(pol.n_primitives)) if hasattr(pol, "primitive_params")
                                              else [])
            res = {}
            for w in who:
                dist, steps, rms = [], [], []
                for seed in WALK_SEEDS:
                    raw, _ = envs.reset(seed=seed)
                    x0 = last = base.data.qpos[:2].copy()
                    n = 0
                    while n < WALK_STEPS:
                        n += 1
                        o = {k: torch.from_numpy(v) for k, v in engine.obs_norm.normalize(raw).items()} \
                            if isinstance(raw, dict) else torch.from_numpy(engine.obs_norm.normalize(raw))
                        with torch.no_grad():
                            if w is None:
                                act = pol.act(o, {}, deterministic=True).actions.numpy()
                            else:
                                mu, _ = pol.primitive_params((o["state"] if isinstance(o, dict) else o).float())
                                act = np.clip(mu[:, w].numpy(), engine.act_low, engine.act_high)
                        raw, _, term, trunc, _ = envs.step(act)
                        if term[0] or trunc[0]:  # the env has reset: where it was before its last step
                            break
                        last = base.data.qpos[:2].copy()
                    moved = last - x0
                    dist.append(float(np.linalg.norm(moved)) if ant else float(moved[0]))
                    steps.append(n)
                    rms.append(float(np.sqrt((act ** 2).mean())))
                res[w] = (float(np.mean(dist)), float(np.mean(steps)), float(np.mean(rms)))
            envs.close()
            own = res[None]
            prims = [res[i][0] for i in who[1:]]
            prim_cell = ", ".join(f"{x:.1f}" for x in prims) if prims else "–"
            ratio = f"{max(prims) / own[0]:.2f}" if prims and own[0] > 0 else "–"
            lines.append(f"| {cand} | {d.parent.name} | {d.name[4:]} | {st['counters']['env_steps']} | "
                         f"{own[0]:.1f}, {own[1]:.0f}, {own[2]:.2f} | {prim_cell} | {ratio} |")
    return _write_table(RESULTS / f"{NAME}_walk.md", lines)


NOISE_STEPS = 400


def noise(runs: Path, cands: list[str], run_dirs: list[Path] = ()) -> str:
    """How noisy each run's final policy still is, and where its means sit against the action box, on the states
    of one ``NOISE_STEPS``-step deterministic episode from ``reset(seed=0)``: the std of the policy's action
    distribution (the geometric mean over the action dimensions, from its entropy; mean over the states), the
    share of the deterministic action's dimensions past the box's edge (clipped by the env), and for a composite
    its primitives' own means and stds and its gates. Writes ``calibration_noise.md``. Why: the composite's skill
    lagged the flat policy's while its exploration noise stayed ~2.5x the flat policy's (findings item 21).
    ``run_dirs``: other run directories measured too (e.g. a sweep's pretrainings), each row named by its path up
    to the seed folder and its config's method."""
    import torch

    torch.set_num_threads(1)
    lines = ["# Noise: how wide each final policy's action distribution still is", "",
             f"`python benchmarks/calibration.py --noise --candidates ...`: the states of one {NOISE_STEPS}-step "
             "episode of each run's final deterministic policy from `reset(seed=0)` (shorter if it falls). Std: "
             "the policy's action std (from its entropy: the geometric mean over the action dimensions), mean "
             "over the states. "
             "Past the box: share of the deterministic action's dimensions beyond the action box (the env clips "
             "them). A composite's primitives: their own means' mean |mean|, the share past the box, their mean "
             "std; its gates' mean. Mean path / std path: the rms over the states, of one action each sampled "
             "from the policy (torch seed 0), of the log-prob's gradient on the primitives' log-std parameters "
             "through the composite's mean (its precision weights), over that through its std.", "",
             "| candidate | method | seed | env steps | steps | std | past the box | primitives: "
             "mean abs mean, past the box, std | gates mean | log-std gradient: mean path / std path |",
             "|---|---|---:|---:|---:|---|---:|---|---:|---:|"]
    from hatrl.runs import read_config

    found = [(cand, d.parent.name, d) for cand in cands for d in sorted((runs / cand).glob("*/seed*"))]
    for d in run_dirs:
        if not (d / "checkpoint.pt").exists():
            raise SystemExit(f"--run-dirs: {d} holds no checkpoint.pt (give a run directory, the folder with "
                             "config.json and checkpoint.pt)")
        if not re.fullmatch(r"seed\d+", d.name):
            raise SystemExit(f"--run-dirs: {d} is not a seed's run directory (its name must be seed<N>, e.g. "
                             ".../pretrain/AntContinuousGoal/hat-.../2M/seed0)")
        cfg = read_config(d)
        # the path up to the seed names the run: its sweep, task, variant and budget
        found.append((_shown(d.parent), cfg.method, d))
    for cand, method, d in found:
        if not (d / "checkpoint.pt").exists():
            continue
        engine, envs, st = _load_final(d)
        pol = engine.policy
        raw, _ = envs.reset(seed=0)
        seen = []
        with torch.no_grad():
            for _ in range(NOISE_STEPS):
                o = {k: torch.from_numpy(v) for k, v in engine.obs_norm.normalize(raw).items()} \
                    if isinstance(raw, dict) else torch.from_numpy(engine.obs_norm.normalize(raw))
                seen.append(o)
                raw, _, term, trunc, _ = envs.step(pol.act(o, {}, deterministic=True).actions.numpy())
                if term[0] or trunc[0]:
                    break
            o = {k: torch.cat([x[k] for x in seen]) for k in seen[0]} if isinstance(seen[0], dict) \
                else torch.cat(seen)
            det = pol.act(o, {}, deterministic=True)
            ent = pol.evaluate(o, det.actions, det.extras).entropy
        envs.close()
        mean = det.actions.numpy()
        a_dim = mean.shape[-1]
        # a Gaussian's entropy is sum(log std) + A/2 log(2 pi e): the std's geometric mean over the dimensions
        std = np.exp((ent.numpy() - 0.5 * a_dim * np.log(2 * np.pi * np.e)) / a_dim)
        low, high = engine.act_low, engine.act_high
        past = float(((mean < low) | (mean > high)).mean())
        prim, gates, paths = "–", "–", "–"
        if hasattr(pol, "primitive_params"):
            with torch.no_grad():
                mu, pls = pol.primitive_params((o["state"] if isinstance(o, dict) else o).float())
            mu = mu.numpy()
            prim = (f"{float(np.abs(mu).mean()):.2f}, {float(((mu < low) | (mu > high)).mean()):.2f}, "
                    f"{float(np.exp(pls.numpy()).mean()):.2f}")
            gates = f"{float(det.extras['weights'].mean()):.2f}"
            paths = f"{_log_std_paths(pol, o):.2f}"
        lines.append(f"| {cand} | {method} | {d.name[4:]} | {st['counters']['env_steps']} | {len(seen)} | "
                     f"{float(std.mean()):.2f} | {past:.2f} | {prim} | {gates} | {paths} |")
    return _write_table(RESULTS / f"{NAME}_noise.md", lines)


def _log_std_paths(pol: Any, obs: Any) -> float:
    """rms over the states ``obs`` (one action each, sampled with torch seed 0) of the log-prob's gradient on
    a composite's state-independent log-std parameters through its mean, over that through its std: the exact
    gradient minus the one with the composite's mean held fixed (the log-std parameters reach the mean only
    through its precision weights), over the latter. NaN for state-dependent stds."""
    import torch

    param = getattr(pol.primitives, "log_std", None)
    if param is None:
        return float("nan")
    torch.manual_seed(0)
    with torch.no_grad():
        actions = pol.act(obs, {}).actions
    per = {}
    try:
        for through_mean in (True, False):
            rows = []
            for i in range(len(actions)):
                pol.zero_grad(set_to_none=True)
                one = {k: v[i:i + 1] for k, v in obs.items()} if isinstance(obs, dict) else obs[i:i + 1]
                mean, log_std = pol._forward(one)[:2]
                mean = mean if through_mean else mean.detach()
                z = (actions[i:i + 1] - mean) * torch.exp(-log_std)
                (-(0.5 * z * z + log_std).sum()).backward()  # the log-prob, up to its constant
                rows.append(param.pre.grad.flatten().clone())
            per[through_mean] = torch.stack(rows)
    finally:
        pol.zero_grad(set_to_none=True)
    return float((per[True] - per[False]).pow(2).mean().sqrt() / per[False].pow(2).mean().sqrt())


LEARNING_CHECK = (("ant-v5costs-zoo", "ant-v5costs-zoo-8env", "flat"),
                  ("cheetah-zoo-hat-norm-g1-nodr", "cheetah-zoo-hat-norm-g1-nodr-8env", "hat"))
"""Issue 16's learning check: (candidate on 1 env x 512 steps, the same on 8 envs x 64, method)."""


def skill_auc(rows: list[dict], upto: int = 1_000_000) -> float:
    """A run's mean skill over its first ``upto`` env steps: the area under its periodic evaluations' curve
    (trapezoid from 0 skill at step 0) divided by the steps covered; NaN if it has not got to ``upto``."""
    got = sorted((r["env_steps"], r["skill"]) for r in rows if r["env_steps"] <= upto * 1.001)
    if not got or got[-1][0] < upto * 0.98:
        return float("nan")
    xs, ys = np.array([0] + [g[0] for g in got], float), np.array([0.0] + [g[1] for g in got])
    return float(np.sum((xs[1:] - xs[:-1]) * (ys[1:] + ys[:-1]) / 2) / xs[-1])


def learning_check(runs: Path, upto: int = 1_000_000) -> str:
    """``--learning-check``: each pair of :data:`LEARNING_CHECK`, per seed, the skill curve's area over ``upto``
    steps (:func:`skill_auc`) and the skill there; writes ``calibration_learning_check.md``."""
    from hatrl.runs import cpu_name

    rows = read_evals(runs)
    lines = ["# Issue 16's learning check: 8 envs x 64 steps against 1 env x 512, the same 512 per update", "",
             f"`python benchmarks/calibration.py --learning-check`; {cpu_name()}, {time.strftime('%Y-%m-%d')}. "
             f"Per seed: the mean skill over the first {upto / 1e6:g}M env steps (the area under the periodic "
             "deterministic evaluations' curve, 5 episodes each, divided by the steps) and the skill at "
             f"{upto / 1e6:g}M. Skill: goals reached per episode (ant), walls crossed (cheetah).", "",
             "| candidate | method | rollout | seed | mean skill over the run | skill at the end |",
             "|---|---|---|---:|---:|---:|"]
    for one, eight, method in LEARNING_CHECK:
        for cand, rollout in ((one, "1 x 512"), (eight, "8 x 64")):
            seeds = sorted({r["seed"] for r in rows if r["candidate"] == cand and r["method"] == method})
            for seed in seeds:
                mine = [r for r in rows if (r["candidate"], r["method"], r["seed"]) == (cand, method, seed)]
                auc, end = skill_auc(mine, upto), _at(mine, upto)
                lines.append(f"| `{cand}` | {method} | {rollout} | {seed} | {auc:.2f} | {end:.1f} |")
    text = "\n".join(lines) + "\n"
    (RESULTS / "calibration_learning_check.md").write_text(text)
    return text


def _same_spaces(a: str, b: str) -> bool:
    """Whether tasks ``a`` and ``b`` have the same observation and action spaces (a policy of one acts in the
    other)."""
    import gymnasium as gym

    import hatrl.envs  # noqa: F401  (registers the tasks)

    ea, eb = gym.make(a), gym.make(b)
    try:
        return ea.observation_space == eb.observation_space and ea.action_space == eb.action_space
    finally:
        ea.close()
        eb.close()


def _end(ev: dict, key: str) -> float:
    return float(ev.get("info_at_end_mean", {}).get(key, float("nan")))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--candidates", default="", help=f"comma-separated, of: {', '.join(CANDIDATES)}")
    ap.add_argument("--methods", default="flat,hat", help="comma-separated, of: flat, hat, mlsh (the ant-mlsh* "
                    "candidates)")
    ap.add_argument("--seeds", default="0", help="comma-separated seeds")
    ap.add_argument("--steps", type=int, default=2_000_000)
    ap.add_argument("--eval-every", type=int, default=25, help="evaluations every this many x 2048 env steps")
    ap.add_argument("--jobs", type=int, default=1, help="runs at once (one CPU core each)")
    ap.add_argument("--runs", type=Path, default=HERE.parent / "runs" / NAME)
    ap.add_argument("--marks", default="250000,500000,1000000,2000000", help="env steps tabulated")
    ap.add_argument("--summarize-only", action="store_true")
    ap.add_argument("--gap", action="store_true", help="evaluate the candidates' finished runs on their transfer "
                    "tasks (calibration_gap.md); train nothing")
    ap.add_argument("--steering", action="store_true", help="measure how much the candidates' final ant policies "
                    "steer by the goal (calibration_steering.md); train nothing")
    ap.add_argument("--walk", action="store_true", help="how far the candidates' final policies, and each "
                    "composite's primitives alone, move the robot (calibration_walk.md); train nothing")
    ap.add_argument("--noise", action="store_true", help="how wide the candidates' final policies' action "
                    "distributions still are, and where their (and their primitives') means sit against the action "
                    "box (calibration_noise.md); train nothing")
    ap.add_argument("--run-dirs", default="", help="--noise: other run directories to measure too, "
                    "comma-separated (e.g. a sweep's pretrainings)")
    ap.add_argument("--learning-check", action="store_true", help="issue 16's 8-env learning check from the runs "
                    "(calibration_learning_check.md); train nothing")
    a = ap.parse_args(argv)
    if a.learning_check:
        print(learning_check(a.runs))
        return
    if a.run_dirs and not a.noise:
        ap.error("--run-dirs goes with --noise (the only measure of other run directories)")
    if a.steering or a.gap or a.walk or a.noise:
        cands = [c for c in a.candidates.split(",") if c]
        bad = [c for c in cands if c not in CANDIDATES]
        if bad or not (cands or (a.noise and a.run_dirs)):
            ap.error(f"unknown or missing --candidates {bad}: candidates are {', '.join(CANDIDATES)}")
        if a.noise:
            print(noise(a.runs, cands, [Path(d) for d in a.run_dirs.split(",") if d]))
        else:
            print((steering if a.steering else walking if a.walk else transfer_gap)(a.runs, cands))
        return
    if not a.summarize_only:
        cands = [c for c in a.candidates.split(",") if c]
        bad = [c for c in cands if c not in CANDIDATES] + [m for m in a.methods.split(",") if m not in METHODS]
        if bad or not cands:
            ap.error(f"unknown or missing --candidates/--methods {bad}: candidates are {', '.join(CANDIDATES)}")
        methods = a.methods.split(",")
        mismatch = [c for c in cands if ("mlsh" in methods) != ("mlsh" in CANDIDATES[c])]
        if mismatch:
            mlsh_cands = ", ".join(c for c in CANDIDATES if "mlsh" in CANDIDATES[c])
            ap.error(f"--methods mlsh goes with the MLSH candidates ({mlsh_cands}) "
                     f"and they with it alone: {', '.join(mismatch)} do not fit --methods {a.methods}")
        jobs = [(c, m, int(s)) for c in cands for m in a.methods.split(",") for s in a.seeds.split(",")]
        with ThreadPoolExecutor(a.jobs) as pool:
            for msg in pool.map(lambda j: run_one(*j, a.steps, a.eval_every, a.runs), jobs):
                print(msg, flush=True)
    print(summarize(a.runs, [int(m) for m in a.marks.split(",")]))


if __name__ == "__main__":
    main()
