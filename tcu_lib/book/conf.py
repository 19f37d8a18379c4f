"""Sphinx configuration of the rendered book (:mod:`tcu_lib.book`, ``make book``).

sphinx-build reads it with ``-c`` from this folder; the sources are staged elsewhere (``build/book/src``).
Nothing here reaches the network: the notebooks are not executed (``make paper`` did that), MathJax is copied
into the book (``sphinx-mathjax-offline``) and ipywidgets' JavaScript is not loaded (no widgets are staged).
"""

project = "Learning-based MPC of a temperature control unit"
author = "The TCU study"
copyright = "the TCU study, MIT licence"
extensions = ["myst_nb", "sphinx-mathjax-offline"]   # the second: MathJax 3 in _static/mathjax, no CDN
root_doc = "index"
exclude_patterns = ["_build", "**.ipynb_checkpoints"]

# notebooks as executed by `make paper`, never run again; outputs as they are
nb_execution_mode = "off"
nb_ipywidgets_js: dict[str, dict[str, str]] = {}    # would load require.js and the widget manager from a CDN
nb_merge_streams = True
nb_render_markdown_format = "myst"                   # generated prose (text/markdown outputs) with $...$ math

# MyST: $...$ and $$...$$ math as on GitHub, anchors for headings so that [..](plant.md#2-equations) resolves
myst_enable_extensions = ["dollarmath", "amsmath"]
myst_dmath_double_inline = True
myst_heading_anchors = 4

html_theme = "sphinx_book_theme"
html_title = project
html_last_updated_fmt: str | None = None             # no build date: the same sources give the same pages
html_theme_options = {
    "home_page_in_toc": True,
    "show_toc_level": 2,
    "use_download_button": True,
    "use_fullscreen_button": False,
    "use_repository_button": False,
}
# light or dark as the reader's system is set (without it the theme logs "invalid theme mode" as an error)
html_context = {"default_mode": "auto"}
