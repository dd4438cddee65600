"""The architecture's import contracts (``[tool.importlinter]`` in pyproject.toml: the layers, and no import cycles
inside a package) hold for this checkout's ``src/``: ``lint-imports`` reports every contract kept, and a broken one
fails the test with its report (which import breaks which contract)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_import_contracts_are_kept():
    exe = Path(sys.executable).with_name("lint-imports")
    assert exe.exists(), f"no {exe}: install the dev extra (import-linter), e.g. `make test`"
    # this checkout's src first, whatever hatrl the environment has installed
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")])}
    run = subprocess.run([str(exe), "--no-cache"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    report = run.stdout + run.stderr
    assert run.returncode == 0, f"an import contract is broken (pyproject.toml, [tool.importlinter]):\n{report}"
    assert "0 broken" in report and "Analyzed" in report, report
