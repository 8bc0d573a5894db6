"""Links from the code and the README into docs/ resolve: the file exists, and so does the heading."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REF = re.compile(r"docs/([a-z0-9_-]+\.md)#([a-z0-9-]+)")


def slug(heading: str) -> str:
    """GitHub's anchor of a markdown heading (lower case, punctuation dropped, spaces to hyphens)."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors(doc: Path) -> set[str]:
    return {slug(line.lstrip("#")) for line in doc.read_text().splitlines() if line.startswith("#")}


def test_slug_matches_github():
    assert slug("Metrics (paper supplementary C.3, D)") == "metrics-paper-supplementary-c3-d"
    assert slug("BA gauge") == "ba-gauge"


def test_code_references_name_existing_headings():
    refs = [(p, m.group(1), m.group(2)) for p in (ROOT / "src" / "ggpt").rglob("*.py")
            for m in REF.finditer(p.read_text())]
    assert refs, "expected the code to name headings in docs/"
    missing = [f"{p.relative_to(ROOT)}: docs/{d}#{a}" for p, d, a in refs
               if not (ROOT / "docs" / d).is_file() or a not in anchors(ROOT / "docs" / d)]
    assert not missing, "references to headings that docs/ lacks:\n" + "\n".join(missing)


def test_readme_links_into_docs_exist():
    links = re.findall(r"\]\((docs/[^)#]+)", (ROOT / "README.md").read_text())
    assert links
    written_elsewhere = {"docs/gpu-training.md"}  # issue 31: another branch writes it
    missing = [link for link in links if not (ROOT / link).exists() and link not in written_elsewhere]
    assert not missing, f"README links to missing files: {missing}"
