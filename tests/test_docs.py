"""The committed documents' links: every relative link and image of the README, the pages under ``docs/``, the
pretrained primitives' README, the results' notes and reports, the benchmarks' index and result pages names a file
of the repository, and every ``#anchor`` a heading of the page it points into (GitHub's anchors), so a clone shows
no broken figure, clip or cross-reference. The README stays a front page, and the benchmarks' index lists every
script."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted({ROOT / "README.md", *ROOT.glob("pretrained/**/*.md"), *ROOT.glob("results/*/*.md"),
               ROOT / "benchmarks" / "README.md", *ROOT.glob("benchmarks/results/*.md"), *ROOT.glob("docs/**/*.md")})
README_MAX_BYTES = 16_000
"""The README is what the project is, its headline result, the quick start, the command line in brief and links
(issue 40); everything else lives in ``docs/``."""
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)|<img[^>]*\ssrc=\"([^\"]+)\"")
FENCE = re.compile(r"^(```|~~~).*?^\1", re.S | re.M)


def anchors(md: str) -> set[str]:
    """GitHub's anchors of a Markdown page's headings: lower case, punctuation but ``-`` and ``_`` dropped,
    spaces as ``-``; a repeated heading gets ``-1``, ``-2``..."""
    out: set[str] = set()
    for line in FENCE.sub("", md).splitlines():
        m = re.match(r"#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not m:
            continue
        slug = re.sub(r"[^\w\- ]", "", m.group(1).lower()).replace(" ", "-")
        base, k = slug, 0
        while slug in out:
            k += 1
            slug = f"{base}-{k}"
        out.add(slug)
    return out


def links(md: str) -> list[str]:
    """The relative link and image targets of a page, outside code blocks and code spans."""
    text = re.sub(r"`[^`\n]*`", "", FENCE.sub("", md))
    return [a or b for a, b in LINK.findall(text)
            if not re.match(r"[a-z][a-z0-9+.-]*:", (a or b), re.I)]


def test_anchors_follow_githubs_rule():
    md = ("# hatrl\n## The result: HAT's walk (standard scale)\n## Skill transfer: `make demo`\n"
          "## Skill transfer: `make demo`\n```\n# not a heading\n```\n")
    assert anchors(md) == {"hatrl", "the-result-hats-walk-standard-scale", "skill-transfer-make-demo",
                           "skill-transfer-make-demo-1"}


def test_links_finds_markdown_and_html_targets_but_not_urls_or_code():
    md = ('see [a](docs/a.md#x), ![f](fig.png "t") <img src="c.gif" width="2"> [w](https://x.org) '
          '`[no](n.md)`\n```\n[no](m.md)\n```\n[top](#top)')
    assert links(md) == ["docs/a.md#x", "fig.png", "c.gif", "#top"]


def broken_links(doc: Path) -> list[str]:
    """Each relative link of ``doc`` whose file is missing, or whose ``#anchor`` no heading of its page has."""
    broken = []
    for target in links(doc.read_text()):
        path, _, frag = target.partition("#")
        dest = (doc.parent / path).resolve() if path else doc
        if not dest.exists():
            broken.append(f"{target}: no such file")
        elif frag and dest.suffix == ".md" and frag not in anchors(dest.read_text()):
            broken.append(f"{target}: no heading of {dest.name} has the anchor #{frag}")
    return broken


def test_a_missing_file_and_a_missing_heading_are_found(tmp_path):
    (tmp_path / "fig.png").write_bytes(b"png")
    (tmp_path / "other.md").write_text("# Other\n## Its part\n")
    doc = tmp_path / "page.md"
    doc.write_text("# Page\n![ok](fig.png) [ok](other.md#its-part) [ok](#page) ![gone](old.png)\n"
                   "[gone](other.md#renamed) [gone](#nowhere)\n")
    assert broken_links(doc) == ["old.png: no such file", "other.md#renamed: no heading of other.md has the "
                                 "anchor #renamed", "#nowhere: no heading of page.md has the anchor #nowhere"]


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_relative_link_of_the_committed_documents_resolves(doc):
    broken = broken_links(doc)
    assert not broken, f"{doc.relative_to(ROOT)} has broken links:\n" + "\n".join(broken)


def test_the_documents_include_the_readme_the_docs_pages_and_the_benchmarks_index():
    names = {d.relative_to(ROOT).as_posix() for d in DOCS}
    assert {"README.md", "benchmarks/README.md", "docs/cli.md", "docs/demo.md"} <= names


def test_the_readme_is_a_front_page_and_links_its_docs_pages():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.encode()) <= README_MAX_BYTES, f"README.md is {len(readme.encode())} bytes; move a part to docs/"
    linked = {t.partition("#")[0] for t in links(readme)}
    pages = {p.relative_to(ROOT).as_posix() for p in (ROOT / "docs").glob("*.md")}
    assert pages and pages <= linked, f"docs pages the README does not link: {sorted(pages - linked)}"
    assert re.search(r"(?m)^make demo\b", readme) and re.search(r"(?m)^make test\b", readme)  # the quick start


def test_the_benchmarks_index_has_one_row_per_script_with_its_kind_and_result_page():
    index = (ROOT / "benchmarks" / "README.md").read_text()
    rows = [[c.strip() for c in ln.strip("|").split("|")] for ln in index.splitlines() if ln.startswith("| [`")]
    scripts = sorted(p.name for p in (ROOT / "benchmarks").glob("*.py"))
    assert sorted(re.match(r"\[`([^`]+)`\]", r[0])[1] for r in rows) == scripts
    for script, _question, kind, results in rows:
        assert kind in ("regression benchmark", "study", "tool"), script
        assert links(results), f"{script}: no result page"  # that each one exists: the broken-links test
