"""Reading results, statistics and figures. Nothing here trains, and only the opt-in clips roll out (render)
saved policies: the rest reads result files only.

* :mod:`~hatrl.analysis.curves` — progress.csv, EMA smoothing, curves aligned across seeds;
* :mod:`~hatrl.analysis.stats` — mean, IQM, percentile-bootstrap CIs across seeds;
* :mod:`~hatrl.analysis.results` — a results directory (manifests, finished runs, rollouts) as series;
* :mod:`~hatrl.analysis.figures` — the paper's figures (PNG and PDF);
* :mod:`~hatrl.analysis.claims` — the paper's claims judged by CI separation;
* :mod:`~hatrl.analysis.report` — ``hatrl report DIR`` -> ``DIR/report.md``;
* :mod:`~hatrl.analysis.clips` — ``hatrl report DIR --clips``: GIFs of each arm's best and median seed.
"""
