"""The repository documents itself: every reference to a design document points into docs/,
names a document and a section that exist, and nothing points outside the repository."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from trimouse.cmd_params import settings_markdown

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
FORMATS = DOCS / "formats.md"

# Names of documents that live outside the repository, spelt in pieces so that this file
# does not name them itself.
OUTSIDE = tuple(
    "".join(parts)
    for parts in (
        ("DESIGN", ".md"),
        ("INTERFACES", ".md"),
        ("CONVENTIONS", ".md"),
        ("..", "/shared"),
        ("/work", "/shared"),
    )
)
DOC_REFERENCE = re.compile(r"docs/([A-Za-z0-9_-]+\.md)")
# "formats.md section 7", "docs/formats.md section 7", "[formats.md](formats.md) section 7"
SECTION_REFERENCE = re.compile(r"formats\.md\)?,?\s+sections?\s+(\d+)")
SECTION_HEADING = re.compile(r"^## (\d+)\. ", re.MULTILINE)
MARKDOWN_LINK = re.compile(r"\]\(([^)#:\s]+\.md)(?:#[^)]*)?\)")


def tracked_texts() -> dict[str, str]:
    """Every tracked file that is text, by its path in the repository."""
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout: the tracked files are unknown")
    listed = subprocess.run(
        ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True
    ).stdout.decode()
    texts = {}
    for name in filter(None, listed.split("\0")):
        path = ROOT / name
        if not path.is_file():
            continue  # deleted in the work tree, not yet in the index
        data = path.read_bytes()
        if b"\0" in data:
            continue  # binary
        texts[name] = data.decode("utf-8", errors="replace")
    return texts


def format_sections() -> list[int]:
    return [int(n) for n in SECTION_HEADING.findall(FORMATS.read_text())]


def test_no_file_points_outside_the_repository() -> None:
    found = [
        f"{name}: {outside}"
        for name, text in tracked_texts().items()
        for outside in OUTSIDE
        if outside in text
    ]
    assert not found, "references to documents outside the repository: " + "; ".join(found)


def test_every_referenced_document_exists() -> None:
    missing = []
    for name, text in tracked_texts().items():
        for doc in sorted(set(DOC_REFERENCE.findall(text))):
            if not (DOCS / doc).is_file():
                missing.append(f"{name}: docs/{doc}")
        if name.startswith("docs/"):
            for link in sorted(set(MARKDOWN_LINK.findall(text))):
                if not ((ROOT / name).parent / link).is_file():
                    missing.append(f"{name}: ({link})")
    assert not missing, "references to documents that do not exist: " + "; ".join(missing)


def test_formats_sections_are_numbered_one_by_one() -> None:
    sections = format_sections()
    assert sections == list(range(1, len(sections) + 1)), sections
    assert len(sections) >= 5  # the public contracts keep their numbers 1-5


def test_every_formats_section_reference_names_a_section() -> None:
    sections = set(format_sections())
    wrong = [
        f"{name}: section {number}"
        for name, text in tracked_texts().items()
        for number in SECTION_REFERENCE.findall(text)
        if int(number) not in sections
    ]
    # formats.md's own "section N" refers to its sections
    own = re.findall(r"(?<![\w.])section (\d+)", FORMATS.read_text())
    wrong += [f"docs/formats.md: section {n}" for n in own if int(n) not in sections]
    assert not wrong, "references to sections docs/formats.md does not have: " + "; ".join(wrong)


def test_every_document_is_in_the_index() -> None:
    index = (DOCS / "README.md").read_text()
    documents = sorted(p.name for p in DOCS.glob("*.md") if p.name != "README.md")
    assert documents, "docs/ holds no documents"
    unlisted = [d for d in documents if f"]({d})" not in index]
    assert not unlisted, f"docs/README.md does not list {', '.join(unlisted)}"


def test_formats_settings_table_is_the_generated_one() -> None:
    text = FORMATS.read_text()
    start = text.index("<!-- settings:start -->\n") + len("<!-- settings:start -->\n")
    end = text.index("<!-- settings:end -->")
    assert text[start:end] == settings_markdown(), "run: trimouse params settings"
