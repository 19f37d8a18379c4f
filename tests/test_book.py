"""The rendered book (``make book``, :mod:`tcu_lib.book`): built by Sphinx without a warning, no broken
internal link or anchor, nothing loaded from the network, and two pages in a headless Chromium with every
figure shown and the math typeset.

The book is built from the executed notebooks of the last ``make paper`` when ``build/`` holds a finished
copy of each; otherwise (CI runs ``make test`` before ``make paper``) from the quick study of
``tests/conftest.py``. The staging rules (links, table of contents, widgets, errors) are checked on a small
repository of their own. Chromium and chromedriver as in ``test_browser.py`` (skipped locally without
them, failing in CI).
"""

from __future__ import annotations

import functools
import http.server
import json
import re
import threading
import time
from pathlib import Path

import pytest
from test_browser import _tools

from tcu_lib import book, paths
from tcu_lib.pipeline import numbered_notebooks

#: The pages opened in Chromium: a notebook with figures and prose math, a note with much math (and the
#: table whose ``|b_c|`` once split a cell).
PAGES = ["notebooks/05_experiments.html", "docs/linear_loss.html"]


# ---------------------------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def executed(request) -> Path:
    """Folder of the executed notebooks: build/ after ``make paper``, else the quick study's."""
    try:
        book.executed_notebooks(paths.BUILD)
        return paths.BUILD
    except book.BookError:
        study = request.getfixturevalue("quick_study")
        assert study.failed == {}, f"the quick study failed: {study.failed}"
        return study.root / "build"


@pytest.fixture(scope="module")
def html(tmp_path_factory, executed) -> Path:
    out = tmp_path_factory.mktemp("book") / "html"
    t0 = time.perf_counter()
    book.build(executed, out)               # BookError with every warning of Sphinx: the test errors
    print(f"book built in {time.perf_counter() - t0:.1f} s from {executed}")
    return out


# ---------------------------------------------------------------------------------------------- the book


@pytest.mark.slow
def test_the_book_has_every_page_and_no_broken_link(html):
    docs = book.docs_pages(paths.ROOT / "docs")
    expected = ["index.html", *(f"docs/{d}.html" for d in docs),
                *(f"notebooks/{nb.stem}.html" for nb in numbered_notebooks()),
                *(p.replace(".md", ".html") for p in book.PROJECT_PAGES if (paths.ROOT / p).is_file())]
    assert [p for p in expected if not (html / p).is_file()] == []
    # the side bar of the landing page lists the notes in the book's order, then the notebooks
    index = (html / "index.html").read_text(encoding="utf-8")
    start = index.index('bd-docs-nav"')
    nav = re.findall(r'href="([^"#]+\.html)"', index[start:index.index("</nav>", start)])
    assert nav == expected[1:]
    assert (html / "_static" / "mathjax" / "tex-chtml.js").is_file()       # MathJax is part of the book
    assert book.broken_links(html) == []


@pytest.mark.slow
def test_the_book_shows_the_executed_outputs_without_widgets(html, executed):
    for copy in book.executed_notebooks(executed):
        cells = json.loads(copy.read_text())["cells"]
        n_png = sum("image/png" in o.get("data", {}) for c in cells for o in c.get("outputs", []))
        page = (html / "notebooks" / copy.with_suffix(".html").name).read_text(encoding="utf-8")
        assert len(re.findall(r'<img [^>]*src="\.\./_images/', page)) == n_png, copy.name
        assert book.WIDGET_MIME not in page and "require.js" not in page and "unpkg" not in page


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, format, *args):
        pass


@pytest.fixture
def server(html):
    handler = functools.partial(_QuietHandler, directory=str(html))
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)    # port 0: a free port
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    try:
        yield f"http://127.0.0.1:{srv.server_address[1]}"
    finally:
        srv.shutdown()
        srv.server_close()


@pytest.mark.browser
@pytest.mark.slow
@pytest.mark.parametrize("page", PAGES)
def test_a_page_shows_its_figures_and_math_in_chromium(server, html, executed, page):
    browser, driver_path = _tools()
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = browser
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1400,2400"):
        opts.add_argument(arg)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    drv = webdriver.Chrome(service=Service(driver_path), options=opts)
    try:
        drv.set_page_load_timeout(60)
        drv.set_script_timeout(60)
        drv.get(f"{server}/{page}")            # returns after the load event: the images are decoded
        imgs = drv.execute_script(
            "return Array.from(document.querySelectorAll('article img')).map(i => ({src: i.getAttribute"
            "('src'), done: i.complete, w: i.naturalWidth, shown: i.getBoundingClientRect().width}));")
        hidden = [i for i in imgs if not (i["done"] and i["w"] > 0 and i["shown"] > 0)]
        assert hidden == [], "images not shown"
        if page.startswith("notebooks/"):
            cells = json.loads((executed / Path(page).with_suffix(".ipynb").name).read_text())["cells"]
            n_png = sum("image/png" in o.get("data", {}) for c in cells for o in c.get("outputs", []))
            assert len(imgs) == n_png > 0
        # after MathJax: formulas typeset without error, and no raw TeX left in the text outside code (a '|'
        # in a table's math splits the cell and leaves "$...(2" in the page: docs/linear_loss.md had one)
        math = drv.execute_async_script(
            "const done = arguments[arguments.length - 1];"
            "MathJax.startup.promise.then(() => {"
            "  const art = document.querySelector('article'), raw = [];"
            "  const w = document.createTreeWalker(art, NodeFilter.SHOW_TEXT);"
            "  for (let n = w.nextNode(); n; n = w.nextNode()) {"
            "    if (n.parentElement.closest('pre, code, mjx-container, script, style')) continue;"
            "    if (/[$]|\\\\[a-zA-Z]+/.test(n.textContent)) raw.push(n.textContent.trim().slice(0, 80));"
            "  }"
            "  done({typeset: art.querySelectorAll('mjx-container').length,"
            "        errors: art.querySelectorAll('mjx-merror').length,"
            "        formulas: art.querySelectorAll('.math').length, raw: raw});"
            "});")
        assert math["typeset"] >= math["formulas"] > 0 and math["errors"] == 0, f"MathJax: {math}"
        assert math["raw"] == [], "TeX not typeset"
        foreign = drv.execute_script("return performance.getEntriesByType('resource').map(e => e.name)"
                                     ".filter(n => !n.startsWith(location.origin));")
        assert foreign == [], "loaded from elsewhere"
        # errors in the console; the browser's own request for /favicon.ico (the book has none) aside
        severe = [e["message"] for e in drv.get_log("browser")
                  if e["level"] == "SEVERE" and "/favicon.ico " not in e["message"]]
        assert severe == [], "errors in the browser console"
        drv.execute_script("const i = document.querySelector('article img'); if (i) i.scrollIntoView();")
        out = paths.BUILD / "browser"
        out.mkdir(parents=True, exist_ok=True)
        drv.save_screenshot(str(out / f"book-{Path(page).stem}.png"))
    finally:
        drv.quit()


# ---------------------------------------------------------------------------------------------- staging rules


def _executed_copy(path: Path, cells: list[dict], exception: bool = False,
                   end: str | None = "2026-12-25") -> None:
    nb = {"cells": cells, "nbformat": 4, "nbformat_minor": 5,
          "metadata": {"papermill": {"exception": exception, "end_time": end}, "widgets": {"state": {}},
                       "kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"},
                       "language_info": {"name": "python"}}}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(nb))


def _code(source: str, outputs: list[dict], tags: tuple[str, ...] = ()) -> dict:
    return {"cell_type": "code", "source": source, "outputs": outputs, "execution_count": 1,
            "metadata": {"tags": list(tags)}}


@pytest.fixture
def repo(tmp_path) -> Path:
    """A small repository: README, docs/ (one page listed first, one not listed), one notebook and its
    executed copy, a figure, a source file."""
    r = tmp_path / "repo"
    for name, text in {
        "README.md": "# The study\n\nNotes: [docs/a.md](docs/a.md), [the guide](CONTRIBUTING.md), "
                     "[the build](Makefile), [the `Makefile`](Makefile).\n",
        "CONTRIBUTING.md": "# Contributing\n\nBack to [the README](README.md#the-study).\n",
        "Makefile": "all:\n",
        "docs/README.md": "# Documentation\n\n| file |\n|---|\n| [`b.md`](b.md) |\n| [`a.md`](a.md) |\n",
        "docs/a.md": "# A\n\n## Two\n\nSee [notebook 01](../notebooks/01_x.ipynb), "
                     "[the code](../tcu_lib/x.py), [back](../README.md#the-study), [b](b.md#b).\n\n"
                     "![a figure](../figures/f.png)\n\n"
                     "```python\n[not a link](nowhere.md)\n| not | $|a table|$ |\n```\n\n"
                     "| case | value |\n|---|---|\n"
                     "| abs | $\\lvert b\\rvert$ |\n",
        "docs/b.md": "# B\n\n$x$\n",
        "docs/z.md": "# Z, listed nowhere\n",
        "tcu_lib/x.py": "",
    }.items():
        (r / name).parent.mkdir(parents=True, exist_ok=True)
        (r / name).write_text(text)
    (r / "figures").mkdir()
    (r / "figures" / "f.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    _executed_copy(r / "notebooks" / "01_x.ipynb", [])
    widget = {"output_type": "display_data", "metadata": {},
              "data": {book.WIDGET_MIME: {"model_id": "m"}, "text/plain": "  0%|"}}
    text = {"output_type": "stream", "name": "stdout", "text": "hello\n"}
    prose = {"output_type": "display_data", "metadata": {},
             "data": {"text/markdown": "As in [a](../docs/a.md)."}}
    _executed_copy(r / "executed" / "01_x.ipynb", [
        {"cell_type": "markdown", "metadata": {}, "source": "# 01\n\nSee [the note](../docs/b.md#b)."},
        _code("quick = True\n", [], ("injected-parameters",)),
        _code("print('hello')\n", [widget, text, prose]),
    ])
    return r


def test_stage_orders_the_pages_rewrites_the_links_and_drops_widgets(repo, tmp_path):
    src = tmp_path / "src"
    docs = book.stage(src, repo / "executed", repo)
    # docs/README first, then its links in order, then the unlisted page; then notebooks, project pages
    assert docs == ["index", "docs/README", "docs/b", "docs/a", "docs/z", "notebooks/01_x", "CONTRIBUTING"]
    index = (src / "index.md").read_text()
    assert "[docs/a.md](docs/a.md)" in index and "[the guide](CONTRIBUTING.md)" in index
    assert "the build (`Makefile`), the `Makefile`." in index                # a file outside the book: text
    toc = index.split("```{toctree}")
    assert len(toc) == 4
    assert ":caption: Documentation\n\nOverview <docs/README>\ndocs/b\ndocs/a\ndocs/z\n```" in toc[1]
    assert "notebooks/01_x\n```" in toc[2] and "CONTRIBUTING\n```" in toc[3]
    a = (src / "docs" / "a.md").read_text()
    assert "[notebook 01](../notebooks/01_x.ipynb)" in a and "[back](../index.md#the-study)" in a
    assert "the code (`tcu_lib/x.py`)" in a and "[b](b.md#b)" in a
    assert "![a figure](../figures/f.png)" in a
    assert (src / "figures" / "f.png").read_bytes() == (repo / "figures" / "f.png").read_bytes()
    assert "[not a link](nowhere.md)" in a                          # code is left alone
    assert "[the README](index.md#the-study)" in (src / "CONTRIBUTING.md").read_text()
    nb = json.loads((src / "notebooks" / "01_x.ipynb").read_text())
    assert "widgets" not in nb["metadata"]
    assert nb["cells"][0]["source"].endswith("[the note](../docs/b.md#b).")
    assert nb["cells"][1]["metadata"]["tags"] == ["injected-parameters", "hide-cell"]
    outs = nb["cells"][2]["outputs"]
    assert [o["output_type"] for o in outs] == ["stream", "display_data"]     # the widget is gone
    assert outs[1]["data"]["text/markdown"] == "As in [a](../docs/a.md)."


@pytest.mark.parametrize(("edit", "match"), [
    (lambda r: (r / "executed" / "01_x.ipynb").unlink(),
     r"no executed copy of 01_x\.ipynb in .*executed \(run `make paper` first"),
    (lambda r: _executed_copy(r / "executed" / "01_x.ipynb", [], exception=True),
     r"01_x\.ipynb is not a finished papermill run \(exception True"),
    (lambda r: _executed_copy(r / "executed" / "01_x.ipynb", [], end=None),
     r"01_x\.ipynb is not a finished papermill run \(exception False, end_time None\)"),
    (lambda r: (r / "notebooks" / "01_x.ipynb").unlink(),
     r"no numbered notebooks \(NN_\*\.ipynb\) in .*notebooks"),
    (lambda r: (r / "docs" / "b.md").write_text("# B\n\n[gone](c.md#x)\n"),
     r"docs/b\.md: the link '\[gone\]\(c\.md#x\)' points at docs/c\.md, which is not a file of the repos"),
    (lambda r: ((r.parent / "secret.md").write_text("# next to the repository"),
                (r / "docs" / "b.md").write_text("# B\n\n[up](../../secret.md)\n")),
     r"docs/b\.md: the link .* points at \.\./secret\.md, which is not a file"),
    (lambda r: (r / "docs" / "b.md").write_text("# B\n\n| a | b |\n|---|---|\n| x | $|b_c|$ |\n"),
     r"docs/b\.md:5: '\|' in \$\|b_c\|\$ splits the table's cell; write \\lvert x\\rvert"),
], ids=["missing", "failed", "interrupted", "no-notebooks", "broken-link", "outside", "table-pipe"])
def test_stage_refuses(repo, tmp_path, edit, match):
    edit(repo)
    with pytest.raises(book.BookError, match=match):
        book.stage(tmp_path / "src", repo / "executed", repo)


def test_a_folder_of_the_users_is_never_emptied(repo, tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("years of work")
    with pytest.raises(book.BookError, match=r"stage: .*mine exists and was not written by tcu_lib\.book "
                                             r"\(no \.tcu-book-src in it\); give a new or empty folder"):
        book.stage(tmp_path / "mine", repo / "executed", repo)
    with pytest.raises(book.BookError, match=r"build: .*mine exists and was not written .*\.tcu-book-html"):
        book.build(repo / "executed", tmp_path / "mine", repo)
    assert (tmp_path / "mine" / "thesis.tex").read_text() == "years of work"
    assert not (tmp_path / "src").exists()                       # refused before anything was staged
    book.stage(tmp_path / "src", repo / "executed", repo)
    book.stage(tmp_path / "src", repo / "executed", repo)        # its own folder: emptied and staged again


@pytest.mark.slow
def test_a_sphinx_warning_fails_the_build_with_its_text(repo, tmp_path):
    (repo / "docs" / "b.md").write_text("# B\n\nSee {ref}`no-such-label`.\n")
    match = r"sphinx-build failed \(exit 1\)[\s\S]*b\.md:3: WARNING: undefined label"
    with pytest.raises(book.BookError, match=match):
        book.build(repo / "executed", tmp_path / "html", repo)


def test_the_command_names_the_missing_notebook(tmp_path, capsys):
    assert book.main(["--executed", str(tmp_path), "--out", str(tmp_path / "html")]) == 2
    first = numbered_notebooks()[0].name
    assert f"no executed copy of {first}" in capsys.readouterr().err
    assert not (tmp_path / "html").exists()


def test_broken_links_finds_each_kind(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "_static").mkdir()
    (tmp_path / "sub" / "index.html").write_text('<h1 id="top">sub</h1>')
    (tmp_path / "b.html").write_text('<h2 id="y">b</h2>')
    (tmp_path / "a.html").write_text(
        '<p id="x"><a href="#x">ok</a> <a href="b.html#y">ok</a> <a href="sub/">ok</a>'
        ' <a href="sub/#top">ok</a>'
        ' <a href="https://arxiv.org/abs/2402.05606">ok, not loaded</a> <a href="mailto:a@b">ok</a>'
        ' <img src="data:image/png;base64,AA"> <a href="#nothere">1</a> <a href="c.html">2</a>'
        ' <a href="b.html#z">3</a> <img src="https://cdn.example/f.png"> <script src="//cdn.example/m.js">'
        '</script> <link rel="stylesheet" href="http://cdn.example/s.css">'
        ' <a href="../outside.html">4</a></p>')
    css = "@import 'https://fonts.example/f.css'; a {background: url(a.svg)}"       # a relative url(): fine
    (tmp_path / "_static" / "t.css").write_text(css)
    (tmp_path / "_static" / "ignored.html").write_text('<a href="nothing.html">not a page of the book</a>')
    assert [str(b) for b in book.broken_links(tmp_path)] == [
        "a.html: #nothere (missing anchor)",
        "a.html: c.html (missing file)",
        "a.html: b.html#z (missing anchor)",
        "a.html: https://cdn.example/f.png (loads from the network)",
        "a.html: //cdn.example/m.js (loads from the network)",
        "a.html: http://cdn.example/s.css (loads from the network)",
        "a.html: ../outside.html (missing file)",
        "_static/t.css: https://fonts.example/f.css (loads from the network)",
    ]
