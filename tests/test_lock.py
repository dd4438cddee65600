"""requirements/lock.txt: every package pinned with hashes, nothing machine-specific, every dependency in it."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _entries() -> dict[str, str]:
    text = (ROOT / "requirements" / "lock.txt").read_text()
    out = {}
    for block in re.split(r"\n(?=\S)", text):
        first = block.splitlines()[0]
        if first.startswith("#") or not first.strip():
            continue
        m = re.match(r"^([A-Za-z0-9_.-]+)==(\S+) \\$", first)
        assert m, f"not an exact pin: {first!r}"
        assert "--hash=sha256:" in block, f"{first}: no hash"
        out[m.group(1).lower().replace("_", "-")] = m.group(2)
    return out


def test_the_lock_pins_every_package_exactly_with_hashes_and_no_local_paths():
    text = (ROOT / "requirements" / "lock.txt").read_text()
    assert "file://" not in text and "/work/" not in text and "\n-e " not in text
    entries = _entries()
    assert entries["torch"].startswith("2.13.0") and len(entries) > 40


def test_every_dependency_and_dev_extra_is_locked():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = meta["dependencies"] + meta["optional-dependencies"]["dev"]
    names = {re.split(r"[\s\[<>=!~;]", r, maxsplit=1)[0].lower().replace("_", "-") for r in reqs}
    missing = names - set(_entries())
    assert not missing, f"{sorted(missing)} are in pyproject.toml but not in the lock: run `make lock`"
