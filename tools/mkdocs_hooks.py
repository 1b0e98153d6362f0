"""MkDocs hooks for the docs site (``make docs``; configured in mkdocs.yml).

README.md, CONTRIBUTING.md and CHANGELOG.md live at the top of the repository, where GitHub
shows them, and link into docs/ (``docs/model.md``). The site has docs/ as its root, so these
hooks add the three files as the pages index.md, contributing.md and changelog.md and rewrite
every relative link for the site: ``docs/X`` becomes ``X``, the three top-level files become
their pages, and a link to any other file of the repository (a scenario, a module), which the
site does not hold, keeps only its text. The files themselves are never changed.
"""

from __future__ import annotations

import posixpath
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: top-level files shown as site pages: repository path -> page
TOP_PAGES = {"README.md": "index.md", "CONTRIBUTING.md": "contributing.md",
             "CHANGELOG.md": "changelog.md"}
_PAGE_SOURCE = {page: src for src, page in TOP_PAGES.items()}

# [text](target) or ![alt](target); the target without spaces, an optional "title" after it
_LINK = re.compile(r"(!?)\[([^\]]*)\]\(([^)\s]+)((?:\s+\"[^\"]*\")?)\)")
_FENCE = re.compile(r"^(```|~~~)")


def _site_target(target: str, page_dir: str, docs: Path) -> str | None:
    """The link target as the site needs it, or None when the site does not hold it.

    ``page_dir`` is the page's folder in the repository, relative to its root ("" for the
    top-level files, "docs" for docs/*.md)."""
    if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith(("#", "/")):
        return target  # absolute URLs, mailto:, in-page anchors: unchanged
    path, _, anchor = target.partition("#")
    repo_path = posixpath.normpath(posixpath.join(page_dir, path))
    if repo_path in TOP_PAGES:
        site_path = TOP_PAGES[repo_path]
    elif repo_path.startswith("docs/") and (docs / repo_path[5:]).exists():
        site_path = repo_path[5:]
    else:
        return None
    # relative to the page's place in the site: docs/ pages and the top pages sit side by side
    return site_path + (f"#{anchor}" if anchor else "")


def rewrite_links(markdown: str, page_dir: str, docs: Path) -> str:
    """Every relative link of a page rewritten for the site (fenced code left as it is)."""
    out, fenced = [], False
    for line in markdown.splitlines(keepends=True):
        if _FENCE.match(line.lstrip()):
            fenced = not fenced
        if fenced or line.startswith("    "):
            out.append(line)
            continue

        def repl(m: re.Match[str]) -> str:
            bang, text, target, title = m.groups()
            new = _site_target(target, page_dir, docs)
            if new is None:
                return text if not bang else f"`{target}`"
            return f"{bang}[{text}]({new}{title})"

        out.append(_LINK.sub(repl, line))
    return "".join(out)


def on_files(files, config):  # noqa: ANN001, ANN201 (mkdocs' Files and MkDocsConfig)
    """Add the top-level files as pages, their links rewritten."""
    from mkdocs.structure.files import File  # here: the link rewriting is tested without mkdocs

    docs = Path(config["docs_dir"])
    for src, page in TOP_PAGES.items():
        text = (ROOT / src).read_text(encoding="utf-8")
        files.append(File.generated(config, page, content=rewrite_links(text, "", docs)))
    return files


def on_page_markdown(markdown: str, page, config, files) -> str:  # noqa: ANN001
    """docs/*.md: links to the top-level files go to their pages, other repository files
    keep their text only."""
    if page.file.src_uri in _PAGE_SOURCE:
        return markdown  # rewritten when it was added
    page_dir = posixpath.join("docs", posixpath.dirname(page.file.src_uri)).rstrip("/")
    return rewrite_links(markdown, page_dir, Path(config["docs_dir"]))
