"""The user docs hang together: the README lists every page of docs/, and no link is broken."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = sorted((ROOT / "docs").glob("*.md"))

pytestmark = pytest.mark.timeout(30)


def _links(path: Path) -> list[str]:
    """The relative targets of the Markdown links and images of ``path``, anchors cut."""
    targets = re.findall(r"\]\(([^)\s#]+)(?:#[^)]*)?\)", path.read_text(encoding="utf-8"))
    return [t for t in targets if not re.match(r"[a-z]+:", t)]


def test_the_readme_lists_every_page_of_the_docs() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    table = readme.split("## Documentation", 1)[1]
    listed = set(re.findall(r"^\| \[docs/([^\]]+\.md)\]", table, flags=re.MULTILINE))
    assert PAGES and listed == {page.name for page in PAGES}


@pytest.mark.parametrize("path", [ROOT / "README.md", ROOT / "CHANGELOG.md", *PAGES], ids=str)
def test_every_relative_link_resolves(path: Path) -> None:
    missing = [t for t in _links(path) if not (path.parent / t).resolve().exists()]
    assert missing == []
