"""The README documents what the code does: the log schema table and every figure the notebooks write."""

import json
import re
import subprocess

import pytest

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


@pytest.mark.notebook
def test_the_bring_your_own_unit_commands_run_as_written(tmp_path):
    """The two lines of "Your own unit, one command", verbatim, in a copy of their folder layout: example
    logs of the heater-only unit, then the import and notebooks 02-04 (quick, as in make test). The
    repository's build/ is left alone: the commands run in a temporary folder whose .venv points at ours."""
    block = README[README.index("### Your own unit, one command"):].split("```bash")[1].split("```")[0]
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
