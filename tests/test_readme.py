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


def test_readme_layout_names_every_module():
    layout = README[README.index("## Repository layout"):]
    missing = [p.stem for p in (paths.ROOT / "tcu_lib").glob("*.py")
               if p.stem != "__init__" and p.stem not in layout]
    assert not missing, f"README's repository layout does not name the modules {missing}"
