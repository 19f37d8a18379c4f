"""The README and the pages it points to document what the code does.

The README is the front door: at most :data:`README_MAX_LINES` lines, the two commands, no dates (history goes
to CHANGELOG.md). The pages it points to hold the rest: the log schema and the bring-your-own commands
(docs/byo.md), every figure the notebooks write (docs/results.md), the layout (CONTRIBUTING.md). Every
relative link of these pages resolves to a file of the repository.
"""

import json
import re
import subprocess

import pytest

from tcu_lib import paths
from tcu_lib.data import schema_table

README = (paths.ROOT / "README.md").read_text()
BYO = (paths.ROOT / "docs" / "byo.md").read_text()
RESULTS = (paths.ROOT / "docs" / "results.md").read_text()
CONTRIBUTING = (paths.ROOT / "CONTRIBUTING.md").read_text()
#: The README is a reference of one screen or three, not a journal.
README_MAX_LINES = 200
#: The pages whose relative links are checked: the README, CONTRIBUTING and every page of docs/.
PAGES = [paths.ROOT / "README.md", paths.ROOT / "CONTRIBUTING.md", paths.ROOT / "CHANGELOG.md",
         *sorted((paths.ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^)#\s]+)(#[^)\s]*)?\)")


def test_the_log_schema_of_the_byo_page_matches_the_code():
    assert schema_table().strip() in BYO, "docs/byo.md's log schema differs from tcu_lib.data.schema_table()"


def test_the_results_page_lists_every_committed_figure_and_its_notebook():
    stems = sorted({p.stem for p in paths.FIGURES.glob("*.png")})
    for stem in stems:
        assert f"figures/{stem}." in RESULTS, f"figure {stem} is not in docs/results.md's figure table"
        assert re.match(r"\d\d_", stem), f"figure {stem} does not carry its notebook's number"


def test_readme_shows_the_two_commands():
    block = README[README.index("## Two commands"):].split("```bash")[1].split("```")[0]
    assert [ln.split("#")[0].strip() for ln in block.strip().splitlines()] == ["make paper", "make test"]


def test_readme_is_short_and_states_no_history():
    lines = README.splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines (at most {README_MAX_LINES})"
    dated = [ln for ln in lines if re.search(r"\b20\d\d-[01]\d-[0-3]\d\b", ln)]
    assert not dated, f"README.md carries dates (history belongs in CHANGELOG.md): {dated[:3]}"


def test_readme_points_to_every_page_of_docs():
    linked = set(re.findall(r"\(docs/(\w+\.md)\)", README))
    pages = {p.name for p in (paths.ROOT / "docs").glob("*.md")} - {"README.md"}
    assert pages <= linked, f"README.md does not point to {sorted(pages - linked)}"


@pytest.mark.parametrize("page", PAGES, ids=[p.relative_to(paths.ROOT).as_posix() for p in PAGES])
def test_every_relative_link_resolves(page):
    """A link to a file of the repository (not a URL) names a file that exists, relative to its page."""
    broken = []
    for target, _anchor in LINK.findall(page.read_text()):
        if "://" in target or target.startswith("mailto:"):
            continue
        if not (page.parent / target).exists():
            broken.append(target)
    assert not broken, f"{page.relative_to(paths.ROOT)}: links to missing files {broken}"


def test_the_layout_in_contributing_matches_the_tree():
    """Every package line of CONTRIBUTING.md's layout lists exactly the modules of that folder."""
    block = CONTRIBUTING[CONTRIBUTING.index("## 2. The layout"):].split("```")[1]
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


@pytest.mark.notebook
def test_the_bring_your_own_unit_commands_run_as_written(tmp_path):
    """The two lines of docs/byo.md's "Your own unit, one command", verbatim, in a copy of their folder
    layout: example logs of the heater-only unit, then the import and notebooks 02-04 (quick, as in make
    test). The repository's build/ is left alone: the commands run in a temporary folder whose .venv points
    at ours."""
    block = BYO[BYO.index("## 2. Your own unit, one command"):].split("```bash")[1].split("```")[0]
    lines = [ln for ln in block.strip().splitlines() if ln.strip()]
    assert len(lines) == 2 and all(ln.startswith(".venv/bin/python -m tcu_lib.byo ") for ln in lines)
    (tmp_path / ".venv").symlink_to(paths.ROOT / ".venv")
    for ln in lines:
        cmd = ln + (" --quick" if "--root" in ln else "")  # make test's short runs; the rest as written
        done = subprocess.run(cmd, shell=True, cwd=tmp_path, capture_output=True, text=True, timeout=900)
        assert done.returncode == 0, f"{ln}\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}"
    study = tmp_path / "build" / "myunit"
    manifest = json.loads((study / "data" / "manifest.json").read_text())
    assert manifest["source"] == "real logs" and manifest["absent_inputs"] == ["u_cool"]
    assert any(g["gaps"] for g in manifest["regrid"])  # the example's logger stall split a log
    model = json.loads((study / "models" / "linear.json").read_text())
    assert model["b_c"] == 0.0  # no cooling valve: b_c held at 0
    assert (study / "models" / "nnarx.json").exists() and (study / "figures" / "04_equilibrium.png").exists()
