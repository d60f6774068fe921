"""The docs point at things that exist: every relative link of README.md and docs/ names an
existing file (and, with ``#anchor``, one of its headings, slugged as GitHub does); every path of
the repository a newcomer's page names in backticks exists; every ``docs/physics.md §N`` a module,
test or doc cites is a numbered section of docs/physics.md."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
#: pages whose backticked repository paths must exist (the pages a newcomer reads first)
GUIDES = ["README.md", "docs/architecture.md", "docs/extending.md"]
LINK = re.compile(r"\]\(([^)\s]+)\)")
#: paths a page's worked example creates (docs/extending.md's ACME gauge), not in the tree
EXAMPLE_PATHS = {"instruments/acme_lc1.py", "instruments/acme_lc1/"}
CODE_PATH = re.compile(r"`((?:labrig|instruments|protocols|data|tests|docs|benchmarks|tools)"
                       r"/[\w./<>*-]*)`")


def _slug(heading: str) -> str:
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", page.read_text(encoding="utf-8"), flags=re.S)
    return {_slug(h) for h in re.findall(r"^#{1,6} (.+)$", text, flags=re.M)}


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(page):
    text = re.sub(r"```.*?```", "", page.read_text(encoding="utf-8"), flags=re.S)
    broken = []
    for target in LINK.findall(text):
        if re.match(r"[a-z]+:", target):
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            broken.append(target)
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            broken.append(target)
    assert broken == []


@pytest.mark.parametrize("page", GUIDES)
def test_named_repository_paths_exist(page):
    missing = []
    for path in CODE_PATH.findall((ROOT / page).read_text(encoding="utf-8")):
        if any(c in path for c in "<>*") or path.startswith("data/runs/") \
                or path in EXAMPLE_PATHS:
            continue
        if not (ROOT / path.rstrip("/")).exists():
            missing.append(path)
    assert missing == []


def test_physics_citations_name_existing_sections():
    sections = set(re.findall(r"^## (\d+)\. ", (ROOT / "docs" / "physics.md").read_text(
        encoding="utf-8"), flags=re.M))
    assert {str(n) for n in range(1, 11)} <= sections
    files = subprocess.run(["git", "ls-files", "*.py", "*.md", "*.toml"], cwd=ROOT, check=True,
                           capture_output=True, text=True).stdout.split()
    bad = []
    for rel in files:
        text = (ROOT / rel).read_text(encoding="utf-8", errors="replace")
        for first, last in re.findall(r"physics\.md[\s`]*§§?\s*(\d+)(?:\s*[-–]\s*(\d+))?", text):
            for n in (first, last):
                if n and n not in sections:
                    bad.append(f"{rel}: §{n}")
    assert bad == []


def test_nothing_cites_files_outside_the_repository():
    """Modules, tests and docs cite docs/physics.md and docs/instruments.md, not the notes the
    project started from, which are not in the repository."""
    outside = re.compile(r"physics[\s-]+notes,?\s+(?:sections?|§)\s*\d|/work/" r"shared/"
                         r"|shared/physics-notes\.md")
    files = subprocess.run(["git", "ls-files", "*.py", "*.md", "*.toml"], cwd=ROOT, check=True,
                           capture_output=True, text=True).stdout.split()
    hits = [rel for rel in files
            if outside.search((ROOT / rel).read_text(encoding="utf-8", errors="replace"))]
    assert hits == []
