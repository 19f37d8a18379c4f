"""The README documents what the code does: the log schema table and every figure the notebooks write."""

import re

from tcu_lib import paths
from tcu_lib.data import schema_table

README = (paths.ROOT / "README.md").read_text()


def test_readme_log_schema_matches_the_code():
    assert schema_table().strip() in README, "README's log schema differs from tcu_lib.data.schema_table()"


def test_readme_lists_every_committed_figure_and_its_notebook():
    stems = sorted({p.stem for p in paths.FIGURES.glob("*.png")})
    for stem in stems:
        assert f"figures/{stem}." in README, f"figure {stem} is not in the README's figure table"
        assert re.match(r"\d\d_", stem), f"figure {stem} does not carry its notebook's number"


def test_readme_shows_the_two_commands():
    assert "make paper" in README and "make test" in README


def test_readme_layout_matches_the_tree():
    """Every package line of the README's layout lists exactly the modules of that folder."""
    block = README[README.index("## Repository layout"):].split("```")[1]
    lines = block.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("tcu_lib/"))
    listed: dict[str, set[str]] = {}
    for ln in lines[start + 1:]:
        if not ln.startswith("  "):
            break
        if ln.startswith("   "):  # a continuation line of the folder above
            names = ln
        else:
            folder, names = ln.split(None, 1)
        names = names.split("—")[0]
        listed.setdefault(folder, set()).update(n.strip() for n in names.split(",") if n.strip())
    lib = paths.ROOT / "tcu_lib"
    actual = {}
    for init in lib.rglob("__init__.py"):
        folder = init.parent
        stems = {p.stem for p in folder.glob("*.py") if p.stem != "__init__"}
        if stems:
            rel = folder.relative_to(lib).as_posix()
            actual["(top)" if rel == "." else rel + "/"] = stems
    assert listed == actual
