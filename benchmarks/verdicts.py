"""How often the report's claim rule calls equal arms different, and how often it separates real differences:
the rule (`hatrl.analysis.claims`: the 95% CI of the difference, Welch's t) beside the one it replaced (two
95% percentile-bootstrap CIs of the mean that do not overlap), on simulated seeds, in one run.

Equal arms from three distributions (normal; lognormal(0, 1), skewed; normal with one seed in four failing 4
standard deviations below, as HAT's seed 2 on the ant), 2-10 seeds per arm; power on normal arms at the
standardized differences the standard scale's ant comparison shows (0.5, 1.0, 1.6). The committed test
(``tests/analysis/test_verdicts.py``) asserts the same rates within their binomial error.

    python benchmarks/verdicts.py
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results" / "verdicts.md"
SEEDS = range(2, 11)


def draw(dist: str, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    if dist == "normal":
        return rng.normal(size=shape)
    if dist == "skewed":
        return rng.lognormal(0.0, 1.0, size=shape)
    return rng.normal(size=shape) - 4.0 * (rng.random(shape) < 0.25)  # "failures"


def overlap_rule(a: np.ndarray, b: np.ndarray, rng: np.random.Generator, n_boot: int, chunk: int = 250) -> np.ndarray:
    out = []
    for i in range(0, a.shape[0], chunk):
        cis = []
        for x in (a[i:i + chunk], b[i:i + chunk]):
            idx = rng.integers(0, x.shape[1], size=(x.shape[0], n_boot, x.shape[1]))
            means = np.take_along_axis(x[:, None, :].repeat(n_boot, 1), idx, axis=2).mean(-1)
            cis.append(np.quantile(means, [0.025, 0.975], axis=1))
        (la, ha), (lb, hb) = cis
        out.append((la > hb) | (ha < lb))
    return np.concatenate(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=20_000, help="samples per cell for the new rule")
    ap.add_argument("--overlap-reps", type=int, default=4000, help="samples per cell for the overlap rule")
    ap.add_argument("--boot", type=int, default=2000, help="bootstrap resamples per CI of the overlap rule")
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args()
    if min(a.reps, a.overlap_reps, a.boot) < 100:
        ap.error("--reps, --overlap-reps and --boot must be >= 100")
    from hatrl.analysis.difference import difference_p

    t0 = time.time()
    rng = np.random.default_rng(0)
    rows = ["| rule | data | " + " | ".join(f"n={n}" for n in SEEDS) + " |", "|---|---|" + "---:|" * len(SEEDS)]
    for dist in ("normal", "skewed", "failures"):
        rates = [(difference_p(draw(dist, rng, (a.reps, n)), draw(dist, rng, (a.reps, n))) < 0.05).mean()
                 for n in SEEDS]
        rows.append(f"| difference (Welch 95%) | {dist} | " + " | ".join(f"{r:.3f}" for r in rates) + " |")
    for dist in ("normal", "skewed", "failures"):
        rates = [overlap_rule(draw(dist, rng, (a.overlap_reps, n)), draw(dist, rng, (a.overlap_reps, n)), rng,
                              a.boot).mean() for n in SEEDS]
        rows.append(f"| CIs apart (replaced) | {dist} | " + " | ".join(f"{r:.3f}" for r in rates) + " |")
    power = ["| rule | d | " + " | ".join(f"n={n}" for n in SEEDS) + " |", "|---|---:|" + "---:|" * len(SEEDS)]
    for d in (0.5, 1.0, 1.6):
        rates = [(difference_p(rng.normal(d, 1, (a.reps, n)), rng.normal(0, 1, (a.reps, n))) < 0.05).mean()
                 for n in SEEDS]
        power.append(f"| difference (Welch 95%) | {d} | " + " | ".join(f"{r:.3f}" for r in rates) + " |")
    for d in (1.0, 1.6):
        rates = [overlap_rule(rng.normal(d, 1, (a.overlap_reps, n)), rng.normal(0, 1, (a.overlap_reps, n)), rng,
                              a.boot).mean() for n in SEEDS]
        power.append(f"| CIs apart (replaced) | {d} | " + " | ".join(f"{r:.3f}" for r in rates) + " |")
    se_new, se_old = math.sqrt(0.05 * 0.95 / a.reps), math.sqrt(0.05 * 0.95 / a.overlap_reps)
    text = "\n".join([
        "# Claim verdicts by simulation: the test on the difference and the overlap rule it replaced", "",
        f"`python benchmarks/verdicts.py` ({time.strftime('%Y-%m-%d')}, {platform.platform()}, Python "
        f"{platform.python_version()}, numpy {np.__version__}; {time.time() - t0:.0f} s). Decision: "
        "[`docs/decisions/verdicts.md`](../../docs/decisions/verdicts.md).", "",
        "## False positives: equal arms called different (holds or reversed), level 0.05", "",
        f"Samples per cell: {a.reps} for the difference (SE of a rate of 0.05: {se_new:.4f}), {a.overlap_reps} "
        f"for the overlap rule ({se_old:.4f}; {a.boot} bootstrap resamples per CI). `normal`: N(0, 1); `skewed`: "
        "lognormal(0, 1); `failures`: N(0, 1) with one seed in four 4 below (a seed that never takes off).", "",
        *rows, "",
        "The test on the difference stays at 0.05 or below, within its standard error, at every seed count "
        "(near 0.05 for normal data from ~8 seeds, below it for fewer seeds and for skewed data: Welch's t is "
        "conservative there). The overlap rule, which the report used "
        "before, calls equal arms different far above its nominal 5% at 2-3 seeds, and below it from ~5 seeds "
        "(two non-overlapping 95% CIs is a stricter test than one at 5%, once the CIs cover).", "",
        "## Power: normal arms, standardized difference d (difference of means / sd), level 0.05", "",
        "d = 0.5: HAT against MCP and Scratch on the standard ant comparison (0.2-0.7 across the four measures); "
        "1.0: HAT - Finetune in final return (1.1); 1.6: \"HAT learns faster than Finetune\" (1.6).", "",
        *power, "",
        "At the effects the committed results show, no test separates HAT from MCP or Scratch within the paper's "
        "10 seeds; the largest (d = 1.6) needs 8 seeds per arm for 80% power. The overlap rule's higher "
        "rates at 2-3 seeds are its false positives, not power.", ""])
    print(text)
    if not a.no_write:
        RESULTS.write_text(text)
        print(f"wrote {RESULTS}", file=sys.stderr)


if __name__ == "__main__":
    main()
