"""The rendered book (``make book``): the README, the notes of ``docs/`` and the executed notebooks as HTML.

Sphinx with MyST-NB and the Sphinx Book Theme (the configuration is :mod:`tcu_lib.book.conf`), built offline:
the notebooks are rendered as ``make paper`` executed them (the copies in ``build/``), never run again;
MathJax is served from the book itself (``sphinx-mathjax-offline``), nothing is fetched from the network by
the build or by a reader's browser. Usage::

    python -m tcu_lib.book                                  # build/NN_*.ipynb -> build/book/html
    python -m tcu_lib.book --executed DIR --out DIR         # other executed copies, another output folder

1. :func:`stage` copies the sources into one Sphinx source folder (``build/book/src``), laid out as the
   repository: the README as the landing page ``index.md``, ``docs/*.md``, ``notebooks/NN_*.ipynb`` (the
   executed copies) and :data:`PROJECT_PAGES`. The table of contents is made from the folders at every
   build (:func:`docs_pages`: ``docs/`` in the order of its README's links, then any other page by name;
   the notebooks by number), so a page added to ``docs/`` appears without a hand-kept list.
2. Links between the repository's files are rewritten for the book (:func:`rewrite_links`): a link to a
   staged page keeps pointing at it (``../README.md`` becomes ``../index.md``), an image is copied along,
   a link to another file of the repository (``../tcu_lib/loop/pi.py``, ``Makefile``) becomes plain text
   naming the file, and a link to nothing is an error. Inline math with ``|`` in a table row (which splits
   the cell) is an error too (:func:`check_tables`).
3. :func:`build` runs ``sphinx-build -W`` (every warning is an error) from scratch into ``build/book/html``;
   :func:`broken_links` checks the HTML: every internal link and ``#anchor`` resolves, and no page loads a
   script, style sheet, image or frame from elsewhere.
"""

from __future__ import annotations

import argparse
import json
import os
import posixpath
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

from .. import paths
from ..pipeline import numbered_notebooks

#: The folder that holds the Sphinx configuration (``conf.py``), passed to sphinx-build as ``-c``.
CONF_DIR = Path(__file__).resolve().parent
#: Default output folder of the HTML.
DEFAULT_OUT = paths.BUILD / "book" / "html"
#: Top-level pages of the repository staged besides the README, when present (in "The project").
PROJECT_PAGES = ("CONTRIBUTING.md", "CHANGELOG.md")
#: Output type of ipywidgets (tqdm's progress bars): no static rendering, dropped from the book (rendering it
#: would load the widget manager from a CDN).
WIDGET_MIME = "application/vnd.jupyter.widget-view+json"
#: File that marks a folder as staged by :func:`stage` (which empties only such a folder, or a new one).
STAGED_MARK = ".tcu-book-src"
#: The same for the HTML folder of :func:`build` (written before Sphinx runs, so a failed build has it too).
HTML_MARK = ".tcu-book-html"
#: Suffixes of files rendered as images when a Markdown image (``![..](path)``) names them.
IMAGE_SUFFIXES = (".png", ".svg", ".jpg", ".jpeg", ".gif")

_LINK = re.compile(r"(?P<code>`+).+?(?P=code)"                      # a code span: left alone
                   r"|(?P<img>!?)\[(?P<text>[^\]\n]*)\]\((?P<target>[^)\s]+)(?P<title>\s+\"[^\"\n]*\")?\)")
_FENCE = re.compile(r"^\s*(`{3,}|~{3,})")
_MATH = re.compile(r"(?<![\\$])\$(?!\$)(?P<tex>(?:\\\$|[^$])+?)\$")


class BookError(RuntimeError):
    """The book cannot be built: a missing or unfinished executed notebook, a broken link in a source,
    a table that Markdown would split, or a warning of Sphinx. The message names the file."""


@dataclass(frozen=True)
class Broken:
    """A reference of the built HTML that does not resolve (:func:`broken_links`)."""

    page: str    #: page that holds it, relative to the HTML folder
    ref: str     #: the ``href``/``src`` as written
    why: str     #: "missing file", "missing anchor" or "loads from the network"

    def __str__(self) -> str:
        return f"{self.page}: {self.ref} ({self.why})"


# ---------------------------------------------------------------------------------------------- staging


def executed_notebooks(executed: Path, sources: Path = paths.NOTEBOOKS) -> list[Path]:
    """The executed copy in ``executed`` of every numbered notebook of ``sources``, in order.

    Raises
    ------
    BookError
        Naming every notebook without an executed copy, or whose copy is not a finished papermill run
        (stopped by an error or interrupted).
    """
    nbs = numbered_notebooks(sources)
    if not nbs:
        raise BookError(f"book: no numbered notebooks (NN_*.ipynb) in {sources}")
    copies = [executed / nb.name for nb in nbs]
    missing = [c.name for c in copies if not c.is_file()]
    if missing:
        raise BookError(f"book: no executed copy of {', '.join(missing)} in {executed} (run `make paper` "
                        "first, or pass --executed DIR with the executed notebooks)")
    for c in copies:
        meta = json.loads(c.read_text(encoding="utf-8")).get("metadata", {}).get("papermill", {})
        if meta.get("exception") or not meta.get("end_time"):
            raise BookError(f"book: {c} is not a finished papermill run (exception {meta.get('exception')}, "
                            f"end_time {meta.get('end_time')}): run `make paper` again")
    return copies


def docs_pages(docs: Path) -> list[str]:
    """Stems of ``docs/*.md`` in the book's order: ``README`` (the folder's index), then the pages in the
    order in which ``docs/README.md`` links them, then every other page by name.

    So the order is kept where the pages are listed anyway, and a page added to ``docs/`` appears even
    before it is listed.

    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as d:
    ...     for n in ("zeta", "plant", "alpha", "mpc"):
    ...         _ = (Path(d) / f"{n}.md").write_text("# x")
    ...     _ = (Path(d) / "README.md").write_text("[`mpc.md`](mpc.md), [plant](plant.md#2-x), [m](mpc.md)")
    ...     docs_pages(Path(d))
    ['README', 'mpc', 'plant', 'alpha', 'zeta']
    """
    stems = {p.stem for p in docs.glob("*.md")}
    index = docs / "README.md"
    listed = re.findall(r"\]\(([^)#/\s]+)\.md(?:#[^)]*)?\)", index.read_text(encoding="utf-8")) \
        if index.is_file() else []
    known = list(dict.fromkeys(s for s in ["README", *listed] if s in stems))
    return known + sorted(stems - set(known))


def rewrite_links(text: str, page: str, staged: dict[str, str],
                  root: Path = paths.ROOT) -> tuple[str, set[str]]:
    """Rewrite the relative links of one Markdown text for the book.

    Parameters
    ----------
    text
        Markdown (a page, a notebook's Markdown cell or Markdown output).
    page
        Repository path of the text's file (``"docs/plant.md"``): relative links start from its folder.
    staged
        Repository path -> path in the book's source folder, of every staged page
        (``{"README.md": "index.md", "docs/plant.md": "docs/plant.md", ...}``).
    root
        The repository, where a link's target is looked for.

    Returns
    -------
    text, assets
        The rewritten text, and the repository paths of the images it shows (to be copied along, to the
        same relative place). External links (``https:``, ``mailto:``), anchors in the page (``#x``) and
        code (spans and fenced blocks) are left as they are.

    Raises
    ------
    BookError
        A link whose target does not exist in the repository (the message names ``page`` and the link).

    Examples
    --------
    >>> staged = {"README.md": "index.md", "docs/plant.md": "docs/plant.md"}
    >>> rewrite_links("see [the plant](plant.md#2-equations) and [the README](../README.md)",
    ...               "docs/nnarx.md", staged)[0]
    'see [the plant](plant.md#2-equations) and [the README](../index.md)'
    >>> rewrite_links("[the PI](../tcu_lib/loop/pi.py), `[not](a link)`", "docs/plant.md", staged)[0]
    'the PI (`tcu_lib/loop/pi.py`), `[not](a link)`'
    """
    here = posixpath.dirname(page)
    base = posixpath.dirname(staged.get(page, page)) or "."      # the page's folder in the book
    assets: set[str] = set()

    def one(m: re.Match[str]) -> str:
        target = m.group("target")
        if m.group("code") or urlsplit(target).scheme or target.startswith(("#", "//")):
            return m.group(0)
        path, _, anchor = target.partition("#")
        repo = posixpath.normpath(posixpath.join(here, unquote(path)))
        if repo.startswith("..") or not (root / repo).exists():
            raise BookError(f"book: {page}: the link {m.group(0)!r} points at {repo}, which is not a file of "
                            "the repository")
        if repo in staged:
            new = posixpath.relpath(staged[repo], base)
            return f"{m.group('img')}[{m.group('text')}]({new}{'#' + anchor if anchor else ''}" \
                   f"{m.group('title') or ''})"
        if m.group("img") and repo.lower().endswith(IMAGE_SUFFIXES):
            assets.add(repo)
            new = posixpath.relpath(repo, base)
            return f"![{m.group('text')}]({new}{m.group('title') or ''})"
        name = repo.rstrip("/") + ("/" if (root / repo).is_dir() else "")
        shown = m.group("text")
        return shown if posixpath.basename(name.rstrip("/")) in shown else f"{shown} (`{name}`)"

    out, fence = [], ""
    for line in text.splitlines(keepends=True):
        f = _FENCE.match(line)
        if fence:
            fence = "" if f and f.group(1)[0] == fence[0] and len(f.group(1)) >= len(fence) else fence
            out.append(line)
        elif f:
            fence = f.group(1)
            out.append(line)
        else:
            out.append(_LINK.sub(one, line))
    return "".join(out), assets


def check_tables(text: str, where: str) -> None:
    """Refuse inline math with a ``|`` in a Markdown table row: the table splits the cell there.

    Raises
    ------
    BookError
        Naming ``where`` and the line; ``\\lvert x\\rvert`` (or ``\\mid``, ``\\Vert``) says the same without
        the character.

    Examples
    --------
    >>> check_tables("| a | $\\\\lvert b\\\\rvert$ |", "x.md")
    >>> check_tables("| a | $|b|$ |", "x.md")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    tcu_lib.book.BookError: book: x.md:1: '|' in $|b|$ splits the table's cell; write ...
    """
    fence = False
    for i, line in enumerate(text.splitlines(), 1):
        if _FENCE.match(line):
            fence = not fence
        if fence or not line.lstrip().startswith("|"):
            continue
        bare = re.sub(r"(`+).+?\1", "", line)
        for m in _MATH.finditer(bare):
            if "|" in m.group("tex"):
                tex = m.group("tex")
                raise BookError(f"book: {where}:{i}: '|' in ${tex}$ splits the table's cell; write "
                                "\\lvert x\\rvert (or \\mid, \\Vert)")


def _notebook(src: Path, page: str, staged: dict[str, str], root: Path) -> tuple[dict, set[str]]:
    """An executed notebook for the book: links rewritten, widgets dropped, papermill's cell folded."""
    nb = json.loads(src.read_text(encoding="utf-8"))
    nb.get("metadata", {}).pop("widgets", None)
    assets: set[str] = set()
    for i, cell in enumerate(nb["cells"]):
        where = f"{src} cell {i}"
        if cell["cell_type"] == "markdown":
            text = "".join(cell["source"])
            check_tables(text, where)
            text, got = rewrite_links(text, page, staged, root)
            cell["source"], assets = text, assets | got
            continue
        if cell["cell_type"] != "code":
            continue
        outputs = []
        for o in cell.get("outputs", []):
            data = o.get("data", {})
            if WIDGET_MIME in data:
                continue
            if "text/markdown" in data:
                text = "".join(data["text/markdown"])
                check_tables(text, f"{where} (Markdown output)")
                data["text/markdown"], got = rewrite_links(text, page, staged, root)
                assets |= got
            outputs.append(o)
        cell["outputs"] = outputs
        tags = cell.setdefault("metadata", {}).setdefault("tags", [])
        if "injected-parameters" in tags and "hide-cell" not in tags:
            tags.append("hide-cell")
    return nb, assets


def _clear(folder: Path, mark: str, who: str) -> None:
    """Remove ``folder`` if it holds the file ``mark`` (written there by an earlier run) or nothing; refuse
    otherwise, so that a mistyped ``--out`` never empties a folder of the user's."""
    if folder.is_dir() and any(folder.iterdir()) and not (folder / mark).is_file():
        raise BookError(f"book: {who}: {folder} exists and was not written by tcu_lib.book (no {mark} in "
                        "it); give a new or empty folder")
    if folder.exists():
        shutil.rmtree(folder)


def _toctree(caption: str, entries: list[str]) -> str:
    head = f"\n```{{toctree}}\n:hidden:\n:maxdepth: 2\n:caption: {caption}\n\n"
    return head + "\n".join(entries) + "\n```\n"


def stage(src: Path, executed: Path = paths.BUILD, root: Path = paths.ROOT) -> list[str]:
    """Write the book's source folder ``src`` (emptied first); return its documents in reading order.

    Parameters
    ----------
    src
        The folder to write (a new one, or one that :func:`stage` wrote before).
    executed
        Folder of the executed notebooks ``NN_*.ipynb`` (``make paper`` leaves them in ``build/``).
    root
        The repository: ``README.md``, ``docs/``, ``notebooks/`` (which notebooks there are).

    The landing page ``index.md`` is the README with the table of contents appended; ``docs/*.md`` go to
    ``docs/``, the executed notebooks (:func:`executed_notebooks`) to ``notebooks/``, the
    :data:`PROJECT_PAGES` and the images the pages show to their repository paths. See the module docstring
    for the rewriting of links.

    Raises
    ------
    BookError
        From :func:`executed_notebooks`, :func:`rewrite_links` and :func:`check_tables`; or when ``src`` is a
        folder with files that :func:`stage` did not write (it is never emptied then).
    """
    notebooks = executed_notebooks(executed, root / "notebooks")
    _clear(src, STAGED_MARK, "stage")
    docs = [f"docs/{s}" for s in docs_pages(root / "docs")]
    nbs = [f"notebooks/{p.stem}" for p in notebooks]
    project = [p.removesuffix(".md") for p in PROJECT_PAGES if (root / p).is_file()]
    staged = {"README.md": "index.md", **{f"{d}.md": f"{d}.md" for d in docs + project},
              **{f"{n}.ipynb": f"{n}.ipynb" for n in nbs}}
    (src / "docs").mkdir(parents=True)
    (src / "notebooks").mkdir()
    (src / STAGED_MARK).write_text("staged by tcu_lib.book.stage; emptied at every build\n")
    assets: set[str] = set()
    for page in ["README.md", *(f"{d}.md" for d in docs + project)]:
        text = (root / page).read_text(encoding="utf-8")
        check_tables(text, page)
        text, got = rewrite_links(text, page, staged, root)
        assets |= got
        if page == "README.md":
            # docs/README is titled "Documentation" too: "Overview" under the caption of that name
            entries = [f"Overview <{d}>" if d == "docs/README" else d for d in docs]
            text += _toctree("Documentation", entries) + _toctree("Notebooks", nbs) + \
                (_toctree("The project", project) if project else "")
        (src / staged[page]).write_text(text, encoding="utf-8")
    for copy, name in zip(notebooks, nbs, strict=True):
        nb, got = _notebook(copy, f"{name}.ipynb", staged, root)
        assets |= got
        (src / f"{name}.ipynb").write_text(json.dumps(nb, indent=1, ensure_ascii=False), encoding="utf-8")
    for a in sorted(assets):
        (src / a).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(root / a, src / a)
    return ["index", *docs, *nbs, *project]


# ---------------------------------------------------------------------------------------------- building


def build(executed: Path = paths.BUILD, out: Path = DEFAULT_OUT, root: Path = paths.ROOT,
          timeout_s: float = 900) -> Path:
    """Stage the sources next to ``out`` (``out/../src``) and build the HTML into ``out``, from scratch.

    Sphinx runs with ``-W --keep-going``: every warning is reported, and any fails the build. Returns ``out``.

    Parameters
    ----------
    executed, root
        As for :func:`stage`.
    out
        The HTML folder (a new one, or one that :func:`build` wrote before); Sphinx's doctrees go to
        ``out/../doctrees``, MyST-NB's output files to ``out/../jupyter_execute``.
    timeout_s
        Limit of the Sphinx run [s].

    Raises
    ------
    BookError
        From :func:`stage`; when ``out`` holds files but no earlier build (no :data:`HTML_MARK`: it is
        never emptied then); or Sphinx's warnings and errors, all of them, when there is one.
    """
    out = paths.resolve(out)
    work = out.parent
    _clear(out, HTML_MARK, "build")
    stage(work / "src", paths.resolve(executed), root)
    out.mkdir(parents=True)
    (out / HTML_MARK).write_text("built by tcu_lib.book.build; emptied at every build\n")
    cmd = [sys.executable, "-m", "sphinx", "-b", "html", "-W", "--keep-going", "-E", "-a", "-q",
           "-c", str(CONF_DIR), "-d", str(work / "doctrees"), str(work / "src"), str(out)]
    env = {**os.environ, "PYTHONHASHSEED": "0"}   # Sphinx's set iterations (search index) in a fixed order
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env, cwd=work)
    if r.returncode != 0 or r.stderr.strip():
        raise BookError(f"book: sphinx-build failed (exit {r.returncode}) on {work / 'src'}:\n"
                        f"{r.stderr.strip()}")
    return out


# ---------------------------------------------------------------------------------------------- checking


class _Refs(HTMLParser):
    """The ids of one HTML page and the references (tag, attribute value) it makes."""

    def __init__(self) -> None:
        super().__init__()
        self.ids: set[str] = set()
        self.refs: list[tuple[str, str]] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = {k: v for k, v in attrs if v is not None}
        if "id" in a:
            self.ids.add(a["id"])
        if tag == "a" and "name" in a:
            self.ids.add(a["name"])
        for key in ("href", "src"):
            if a.get(key):
                self.refs.append((tag, a[key]))


#: Tags whose reference the browser loads with the page (an ``<a>`` is only followed when clicked).
_LOADED = {"script", "link", "img", "iframe", "source", "video", "audio", "embed", "object"}


def broken_links(html: Path) -> list[Broken]:
    """Every reference of the built book that does not resolve.

    Each HTML page outside ``_static/`` and ``_sources/`` is read; a relative ``href``/``src`` must name a
    file of the book (a folder: its ``index.html``), a ``#fragment`` an ``id`` of the page it points at. A
    script, style sheet, image, frame or media element from another host ``loads from the network``; so
    does a ``url(http...)`` or ``@import`` of another host in a style sheet of ``_static/``. External
    ``<a>`` links are allowed (a reader follows them, the page does not load them).

    Examples
    --------
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as d:
    ...     _ = (Path(d) / "a.html").write_text('<p id="x"><a href="#x">.</a><a href="b.html#y">.</a>'
    ...                                          '<script src="https://cdn.example/m.js"></script></p>')
    ...     _ = (Path(d) / "b.html").write_text('<h1 id="z">b</h1>')
    ...     [str(b) for b in broken_links(Path(d))]
    ['a.html: b.html#y (missing anchor)', 'a.html: https://cdn.example/m.js (loads from the network)']
    """
    html = html.resolve()
    parsed: dict[Path, _Refs] = {}

    def refs(p: Path) -> _Refs:
        if p not in parsed:
            parsed[p] = _Refs()
            parsed[p].feed(p.read_text(encoding="utf-8", errors="replace"))
        return parsed[p]

    bad: list[Broken] = []
    for page in sorted(html.rglob("*.html")):
        rel = page.relative_to(html)
        if rel.parts[0] in ("_static", "_sources"):
            continue
        for tag, ref in refs(page).refs:
            u = urlsplit(ref)
            if u.scheme in ("http", "https") or ref.startswith("//"):
                if tag in _LOADED:
                    bad.append(Broken(rel.as_posix(), ref, "loads from the network"))
                continue
            if u.scheme:                                  # mailto:, data:, javascript:
                continue
            target = (page.parent / unquote(u.path)).resolve() if u.path else page
            if target.is_dir():
                target = target / "index.html"
            if not target.is_file() or not target.is_relative_to(html):
                bad.append(Broken(rel.as_posix(), ref, "missing file"))
            elif u.fragment and target.suffix == ".html" and unquote(u.fragment) not in refs(target).ids:
                bad.append(Broken(rel.as_posix(), ref, "missing anchor"))
    foreign = re.compile(r"(?:url\(\s*['\"]?|@import\s+['\"])((?:https?:)?//[^'\")\s]+)")
    for css in sorted((html / "_static").rglob("*.css")) if (html / "_static").is_dir() else ():
        for m in foreign.finditer(css.read_text(encoding="utf-8", errors="replace")):
            bad.append(Broken(css.relative_to(html).as_posix(), m.group(1), "loads from the network"))
    return bad


# ---------------------------------------------------------------------------------------------- command line


def main(argv: list[str] | None = None) -> int:
    """``python -m tcu_lib.book``: build the book, check its links; 0 on success, 1 on broken links,
    2 when it cannot be built (the reason on stderr)."""
    ap = argparse.ArgumentParser(prog="python -m tcu_lib.book", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--executed", type=Path, default=paths.BUILD,
                    help="folder of the executed notebooks NN_*.ipynb (default: build/, where `make paper` "
                         "leaves them)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT,
                    help="folder of the HTML (default: build/book/html; the sources are staged next to it)")
    args = ap.parse_args(argv)
    try:
        out = build(args.executed, args.out)
    except BookError as exc:
        print(exc, file=sys.stderr)
        return 2
    bad = broken_links(out)
    for b in bad:
        print(f"book: broken: {b}", file=sys.stderr)
    if bad:
        return 1
    print(f"book: {out / 'index.html'}")
    return 0
