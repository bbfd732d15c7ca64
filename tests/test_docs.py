"""The front door and the docs: the README within its limits, every relative link of the
README and of docs/ resolving to a file of the repository, and the generated CLI reference
(docs/cli.md) up to date. `make test` also builds the site strictly (`mkdocs build
--strict`), which checks links between pages and their anchors."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").rglob("*.md"))
MAX_LINES, MAX_WIDTH = 150, 100

_FENCE = re.compile(r"^(```|~~~).*?^\1[^\n]*$", re.M | re.S)
_CODE_SPAN = re.compile(r"(`+).+?\1", re.S)
_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_EXTERNAL = re.compile(r"^[a-z][a-z0-9+.-]*:", re.I)  # http:, https:, mailto: ...


def links(path: Path) -> list[str]:
    """The link and image targets of a Markdown file, outside code blocks and code spans."""
    text = _CODE_SPAN.sub("", _FENCE.sub("", path.read_text()))
    return _LINK.findall(text)


def test_readme_is_within_its_limits():
    lines = README.read_text().splitlines()
    assert len(lines) <= MAX_LINES, f"README.md has {len(lines)} lines, at most {MAX_LINES}"
    wide = [i + 1 for i, line in enumerate(lines) if len(line) > MAX_WIDTH]
    assert not wide, f"README.md lines over {MAX_WIDTH} characters: {wide}"


@pytest.mark.parametrize("path", [README, *DOCS], ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves_to_a_file(path):
    broken = []
    for target in links(path):
        if _EXTERNAL.match(target) or target.startswith("#"):
            continue
        file = target.split("#", 1)[0].split("?", 1)[0]
        resolved = (path.parent / file).resolve()
        if not resolved.is_relative_to(ROOT) or not resolved.is_file():
            broken.append(target)
    assert not broken, f"{path.relative_to(ROOT)}: links to no file of the repository: {broken}"


def test_the_link_finder_sees_links_and_skips_code():
    sample = ROOT / "docs" / "index.md"
    found = links(sample)
    assert "results.md" in found and "cli.md" in found
    assert not any(" " in target for target in found)


@pytest.mark.parametrize("path", [README, *DOCS], ids=lambda p: str(p.relative_to(ROOT)))
def test_the_docs_name_no_path_of_a_particular_machine(path):
    text = path.read_text()
    for needle in ("/work/", "/home/", "../shared"):
        assert needle not in text, f"{path.relative_to(ROOT)} names {needle}"


def test_the_cli_reference_is_up_to_date():
    """What ``scripts/cli_reference.py --check`` compares, here in this process."""
    spec = importlib.util.spec_from_file_location("cli_reference",
                                                  ROOT / "scripts" / "cli_reference.py")
    assert spec is not None and spec.loader is not None
    reference = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(reference)
    assert reference.render() == reference.TARGET.read_text(), \
        "docs/cli.md is stale: run python scripts/cli_reference.py"
