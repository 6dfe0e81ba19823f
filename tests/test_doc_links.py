"""The documents' references resolve inside the repository: every relative Markdown link
names a file that exists (and, for a Markdown file, a heading its anchor names), and
every repository path a document quotes in backticks exists."""

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
DOCS = sorted([REPO / "README.md", REPO / "BENCHMARKS.md", REPO / "CONTRIBUTING.md", *(REPO / "docs").glob("*.md")])
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
QUOTED_PATH = re.compile(r"`((?:hopper|kernels|cli|tests|scripts|docs|archive)/[\w./-]+\.(?:py|md|toml|json|h5|npz|pro|png))`")


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    text = path.read_text()
    found = {slug(m.group(1)) for m in re.finditer(r"^#{1,6} (.+)$", text, re.M)}
    return found | set(re.findall(r'<a id="([^"]+)"', text))


def references(doc: Path):
    text = re.sub(r"```.*?```", "", doc.read_text(), flags=re.S)  # commands, not references
    for m in LINK.finditer(text):
        target = m.group(1)
        if not re.match(r"^[a-z]+:", target):  # http:, https:, mailto:
            yield target
    for m in QUOTED_PATH.finditer(text):
        yield "/" + m.group(1)  # repository-relative


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(REPO)))
def test_every_reference_of_a_document_resolves(doc):
    broken = []
    for target in references(doc):
        file, _, anchor = target.partition("#")
        path = doc if not file else (REPO / file.lstrip("/") if file.startswith("/") else doc.parent / file)
        if not path.exists():
            broken.append(f"{target}: no such file")
        elif anchor and path.suffix == ".md" and anchor not in anchors(path):
            broken.append(f"{target}: no heading #{anchor} in {path.relative_to(REPO)}")
    assert not broken, "\n".join(broken)


def test_anchors_are_github_slugs():
    design = anchors(REPO / "docs" / "design.md")
    assert {"certified-clogs", "devices-and-batching"} <= design
    assert slug("`--device cuda`") == "--device-cuda" and slug("Batching: trials per launch") == "batching-trials-per-launch"
    assert "no-such-heading" not in design
