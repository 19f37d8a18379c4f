"""environment.lock installs with ``pip --require-hashes`` on a fresh machine (see tests/lock_extras.py)."""

from __future__ import annotations

from pathlib import Path

import lock_extras

LOCK = Path(__file__).resolve().parents[1] / "environment.lock"


def test_every_extra_requirement_is_pinned():
    missing = lock_extras.missing_lines(LOCK.read_text())
    assert not missing, ("environment.lock lacks pinned lines for requirements with extras "
                         "(pip --require-hashes refuses them); "
                         "run `.venv/bin/python tests/lock_extras.py environment.lock`:\n"
                         + "".join(missing))


def test_the_known_extras_are_found():
    # the two that broke a fresh install; if these are not detected the check above cannot fail
    found = lock_extras.needed(LOCK.read_text())
    assert found.get("urllib3[socks]") == "selenium"
    assert found.get("markdown-it-py[linkify]") == "textual"


def test_missing_line_copies_the_base_pin():
    text = ("markdown-it-py==4.3.0 \\\n    --hash=sha256:aa \\\n    --hash=sha256:bb\n    # via rich\n"
            "textual==8.2.8 \\\n    --hash=sha256:cc\n    # via x\n")
    lines = lock_extras.missing_lines(text)
    assert lines == ["markdown-it-py[linkify]==4.3.0 \\\n    --hash=sha256:aa \\\n    --hash=sha256:bb\n"
                     "    # via textual\n"]
