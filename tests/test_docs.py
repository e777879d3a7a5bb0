"""The README, the docs and the notebooks point only at what this repository holds: every
relative link resolves, and every repository path they name in backticks exists."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
#: Top-level folders of the repository: a backticked name that starts with one is a path here.
TOP = ("docs/", "studies/", "scenes/", "notebooks/", "tests/", "coopjax/", ".ci/")


def _tracked() -> set[str] | None:
    """The repository's files and folders as git holds them (None outside a git checkout): a
    page may name only what a fresh clone has, not a run's output left in this checkout."""
    try:
        names = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, capture_output=True,
                               text=True, check=True).stdout.split("\n")
    except (OSError, subprocess.CalledProcessError):
        return None
    found = set()
    for name in filter(None, names):
        parts = name.split("/")
        found.update("/".join(parts[:i]) for i in range(1, len(parts) + 1))
    return found


TRACKED = _tracked()


def _exists(path: Path) -> bool:
    path = path.resolve()
    if TRACKED is None or not path.is_relative_to(ROOT):
        return path.exists()
    return path == ROOT or str(path.relative_to(ROOT)) in TRACKED


LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
CODE = re.compile(r"`([^`\s]+)`")


def _named_paths(text: str) -> list[str]:
    """Backticked repository paths (without a trailing ':' or options); placeholders such as
    <gains> or DIR mark user outputs and are skipped."""
    out = []
    for token in CODE.findall(text):
        token = token.rstrip(".,:;")
        if token.startswith(TOP) and not re.search(r"[<>*{}$]|DIR|FILE|NAME", token):
            out.append(token.split("::")[0])
    return out


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_relative_link_resolves(page):
    text = page.read_text()
    broken = [t for t in LINK.findall(text) if not re.match(r"[a-z]+:|#", t)
              and not _exists(page.parent / t.split("#")[0])]
    assert not broken, f"{page.relative_to(ROOT)} links to missing {broken}"


@pytest.mark.parametrize("source", PAGES + NOTEBOOKS, ids=lambda p: p.name)
def test_every_path_named_exists(source):
    if source.suffix == ".ipynb":
        text = "\n".join("".join(c["source"]) for c in json.loads(source.read_text())["cells"])
    else:
        text = source.read_text()
    missing = [p for p in _named_paths(text) if not _exists(ROOT / p)]
    assert not missing, f"{source.relative_to(ROOT)} names missing {missing}"
    assert "shared/" not in text, f"{source.relative_to(ROOT)} points outside the repository"


def test_the_readme_is_a_front_door():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 250
    assert not [ln for ln in lines if re.search(r"issue #\d+", ln)]


def test_the_checks_catch_a_missing_path_and_a_broken_link():
    """The checkers themselves: a named path that is not here is found, a placeholder is not."""
    assert _named_paths("run `docs/nowhere.md` or `studies/gpu/session.sh`, into `docs/<name>/` or `runs/x`") == [
        "docs/nowhere.md", "studies/gpu/session.sh"]
    assert LINK.findall("[a](saturation.md) and [b](https://example.org)") == ["saturation.md", "https://example.org"]


#: What a user reads: the README, the docs, the studies' pages and the notebooks.
USER_TEXT = PAGES + sorted((ROOT / "docs" / "results").rglob("*.md")) + sorted((ROOT / "studies").rglob("README.md")) \
    + NOTEBOOKS
ISSUE_NUMBER = re.compile(r"\bissues? ?#?\d+|#\d{2,}\b", re.IGNORECASE)


def test_no_page_a_user_reads_names_an_issue_number():
    """Development history stays out of the user's pages: no "issue 13" or "#15"."""
    found = [f"{p.relative_to(ROOT)}: {m.group(0)!r}" for p in USER_TEXT for m in ISSUE_NUMBER.finditer(p.read_text())]
    assert not found, found
    assert ISSUE_NUMBER.search("the GPU study (issue #15)") and ISSUE_NUMBER.search("issue 13's command")
