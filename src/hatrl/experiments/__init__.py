"""The paper's experiments as one command each: ``hatrl experiment NAME --scale quick|paper --out DIR``.

Modules, in the order a sweep uses them:

* :mod:`~hatrl.experiments.specs` — the six experiments (comparison, transfer-range, period, ablation,
  primitive-quality, trajectories) as data: arms (one curve of a figure each) of the paper's methods as hatrl
  methods (:mod:`hatrl.paper`); :mod:`~hatrl.experiments.scales` — the scales (seeds, budgets, settings, and why);
  :mod:`~hatrl.experiments.costs` — what a job costs (the throughput model behind ``--dry-run`` and the job order).
* :mod:`~hatrl.experiments.jobs` — arms -> the job graph: one job per (task, method, seed, phase), equal work
  under equal ids, so a pretraining is shared by every transfer (and experiment) that needs it; staged runs
  (several checkpoints along one run) as chains of ``extend`` jobs.
* :mod:`~hatrl.experiments.work` — what a job does in its worker, and "finished" decided from the results.
* :mod:`~hatrl.experiments.runner` — the scheduler: skip finished, resume interrupted, retry failed, block
  dependents; :mod:`~hatrl.experiments.status` — its live view with ETA and ``sweep/status.json``;
  :mod:`~hatrl.experiments.backends` — local worker processes or Ray.
* :mod:`~hatrl.experiments.rollouts` — trajectories of saved policies (ant torso xy).
* :mod:`~hatrl.experiments.suite` — ``hatrl experiment``: plan, write manifests, sweep, report.

Usage::

    hatrl experiment comparison --scale quick --out results/quick        # 2 local workers on this machine
    hatrl experiment all --scale quick --out results/quick --dry-run     # the jobs and their CPU-hours
    hatrl experiment comparison --scale quick --out results/quick        # again: skips what is finished
    hatrl report results/quick                                           # figures + report.md, no training
    ray start --head; hatrl experiment all --scale paper --out /shared/paper --backend ray --address auto

Run every experiment into the same ``--out``: jobs they share (HAT's pretraining feeds the comparison, the period
sweep and the ablation) then run once, and the report covers them all. On a cluster, ``--out`` must be one
shared filesystem path, the same on the driver and on every node.

Results directory layout::

    DIR/experiments/<name>.json     manifest: arms, their panels/labels and job ids per seed (the report's index)
    DIR/runs/...                    run directories (config.json, progress.csv, checkpoint.pt), see jobs.py
    DIR/rollouts/...                rollout.json of each rollout job
    DIR/sweep/                      jobs/<job>.json (status, attempts, errors), logs/, events.jsonl, status.json
    DIR/figures/, DIR/report.md     from ``hatrl report`` (also written at the end of every sweep)

Nothing here imports a method's module: methods are looked up by name in the registry when a graph is planned.
"""

from hatrl.experiments.jobs import Job, JobGraph, plan
from hatrl.experiments.runner import Sweep, SweepResult
from hatrl.experiments.scales import SCALES, Scale
from hatrl.experiments.specs import EXPERIMENTS
from hatrl.experiments.suite import run_experiments
from hatrl.paper import PAPER_METHODS

__all__ = ["EXPERIMENTS", "PAPER_METHODS", "SCALES", "Job", "JobGraph", "Scale", "Sweep", "SweepResult", "plan",
           "run_experiments"]
