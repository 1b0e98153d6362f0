"""Every internal link of the documentation resolves: README.md, CONTRIBUTING.md, CHANGELOG.md
and docs/*.md. A link to a file needs the file; a link with #anchor needs a heading whose
GitHub slug is that anchor (in the target file, or in the same file for "#anchor" alone).
Links to web addresses are not followed (no network). Fast: text only."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = sorted([ROOT / "README.md", ROOT / "CONTRIBUTING.md", ROOT / "CHANGELOG.md",
               *(ROOT / "docs").glob("*.md")])

_FENCE = re.compile(r"^\s*(```|~~~)")
_LINK = re.compile(r"!?\[(?:[^\]]*)\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
_HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")


def prose_lines(text: str) -> list[str]:
    """The lines outside fenced and indented code blocks (links there are examples)."""
    out, fenced = [], False
    for line in text.splitlines():
        if _FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced and not line.startswith("    "):
            out.append(line)
    return out


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: markup dropped, lower case, punctuation removed but
    - and _, each space a hyphen."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link keeps its text
    text = re.sub(r"[`*]", "", text).strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """Every heading anchor of a Markdown file, duplicates numbered as GitHub numbers them."""
    seen: dict[str, int] = {}
    out = set()
    for line in prose_lines(path.read_text(encoding="utf-8")):
        m = _HEADING.match(line)
        if not m:
            continue
        s = slug(m.group(2))
        n = seen.get(s, 0)
        seen[s] = n + 1
        out.add(s if n == 0 else f"{s}-{n}")
    return out


def links(path: Path) -> list[str]:
    return [t for line in prose_lines(path.read_text(encoding="utf-8"))
            for t in _LINK.findall(line)]


def broken_links(path: Path) -> list[str]:
    """The internal links of one file that do not resolve, each with the reason."""
    bad = []
    for target in links(path):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):
            continue  # https:, mailto: ...: not followed
        file_part, _, anchor = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        if file_part.startswith("/"):
            bad.append(f"{target}: an absolute path (use a relative link)")
        elif not dest.exists():
            bad.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            bad.append(f"{target}: no heading with the anchor #{anchor} in {dest.name}")
    return bad


@pytest.mark.parametrize("path", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_internal_link_resolves(path: Path) -> None:
    assert broken_links(path) == [], path


def test_the_documentation_is_all_found() -> None:
    """The files the test reads exist, and the docs folder is not empty: a moved README or
    docs folder would otherwise leave nothing to check."""
    assert all(p.is_file() for p in DOCS)
    assert len(DOCS) > 3 and any(p.parent.name == "docs" for p in DOCS)


def test_the_checker_finds_broken_links(tmp_path: Path) -> None:
    """The checker itself: a missing file, a missing anchor and an absolute path are reported;
    a good file link, a good anchor (also of a heading with code and punctuation, and a second
    heading of the same text), a web address and a link inside a code block are not."""
    (tmp_path / "other.md").write_text("# Other\n\n## `kbplan sweep`: a grid, again\n\n"
                                       "## Twice\n\n## Twice\n")
    page = tmp_path / "page.md"
    page.write_text(
        "# Page\n\n## Local heading\n\n"
        "[ok](other.md) [ok](other.md#kbplan-sweep-a-grid-again) [ok](other.md#twice-1)\n"
        "[ok](#local-heading) [web](https://example.org/x.md)\n"
        "[gone](missing.md) [no anchor](other.md#nowhere) [abs](/etc/passwd)\n"
        "```\n[in code](missing_in_code.md)\n```\n"
        "    [indented code](missing_indented.md)\n")
    bad = broken_links(page)
    assert [b.split(":")[0] for b in bad] == ["missing.md", "other.md#nowhere", "/etc/passwd"]


def test_the_readme_python_snippet_names_what_exists() -> None:
    """The README's Python snippet imports only names the package has (a rename in the code
    would otherwise leave the user guide's first example broken); running it is the slow
    test below."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "the README has no Python snippet"
    imports = [ln for b in blocks for ln in b.splitlines()
               if re.match(r"^(from \S+ )?import ", ln)]
    assert imports
    exec("\n".join(imports), {})  # noqa: S102 (the repository's own README)


@pytest.mark.slow
def test_the_readme_python_snippet_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The README's snippet, run from a folder outside the repository as a user would."""
    monkeypatch.chdir(tmp_path)
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    code = re.findall(r"```python\n(.*?)```", text, flags=re.S)[0]
    exec(code, {"__name__": "snippet"})  # noqa: S102
    assert not any(tmp_path.iterdir())  # the API writes nothing unasked


def test_every_docs_page_is_in_the_site_navigation() -> None:
    """mkdocs.yml's nav lists every docs/*.md page and names no missing one (a page left out
    is unreachable on the site; `make docs` fails on it too, but needs the [docs] extra)."""
    import yaml

    def pages(nav: object) -> list[str]:
        if isinstance(nav, str):
            return [nav]
        if isinstance(nav, list):
            return [p for item in nav for p in pages(item)]
        if isinstance(nav, dict):
            return [p for v in nav.values() for p in pages(v)]
        return []

    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"))
    listed = set(pages(config["nav"]))
    generated = {"index.md", "contributing.md", "changelog.md"}  # tools/mkdocs_hooks.py
    on_disk = {p.name for p in (ROOT / "docs").glob("*.md")}
    assert on_disk - listed == set(), "docs pages missing from mkdocs.yml's nav"
    assert listed - on_disk - generated == set(), "nav entries without a page"


def test_the_site_rewrites_links_for_its_layout(tmp_path: Path) -> None:
    """tools/mkdocs_hooks.py: the README's links into docs/ lose the prefix, the top-level
    files become their pages, a link to another repository file keeps its text only, web
    links, anchors and code stay as they are."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("mkdocs_hooks", ROOT / "tools/mkdocs_hooks.py")
    hooks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hooks)
    docs = tmp_path / "docs"
    (docs / "img").mkdir(parents=True)
    (docs / "model.md").write_text("# Model\n")
    (docs / "img" / "a.png").write_bytes(b"")
    readme = ("[m](docs/model.md#x) ![f](docs/img/a.png) [c](CONTRIBUTING.md) "
              "[s](scenarios/a.yaml) [w](https://example.org) [h](#here)\n"
              "    [code](docs/model.md)\n")
    assert hooks.rewrite_links(readme, "", docs) == (
        "[m](model.md#x) ![f](img/a.png) [c](contributing.md) s [w](https://example.org) "
        "[h](#here)\n    [code](docs/model.md)\n")
    page = "[r](../README.md#api) [p](model.md) [t](../tools/x.py)\n"
    assert hooks.rewrite_links(page, "docs", docs) == "[r](index.md#api) [p](model.md) t\n"
