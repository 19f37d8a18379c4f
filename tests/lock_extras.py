"""Requirements with extras that environment.lock must name itself, for ``pip install --require-hashes``.

pip in hash-checking mode treats a dependency's requirement with an extra (selenium's ``urllib3[socks]``,
textual's ``markdown-it-py[linkify]``) as a requirement of its own, which must be pinned with ``==`` in the
lock; uv's ``pip compile`` writes only the base package. Without the pinned line the install fails on a fresh
machine as soon as the registry holds a newer release than the lock ("all requirements must have their
versions pinned with =="). This module lists the missing lines from the metadata of the environment it runs
in; the test ``tests/test_lock.py`` fails while one is missing, and ``make lock`` appends them, run in a
scratch venv that holds the versions just locked (installed without dependencies, which pip allows without
the extra pins) rather than in ``.venv``, which still holds the old lock's.
"""

from __future__ import annotations

import re
import sys
from importlib import metadata
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name


def pinned(lock_text: str) -> dict[str, tuple[str, str]]:
    """``name[extras]`` (canonical, extras sorted) -> (version, hash block) for each pin of the lock."""
    out = {}
    for m in re.finditer(r"^([A-Za-z0-9._-]+)(\[[^\]]+\])?==(\S+) \\\n((?:    --hash=\S+(?: \\)?\n)+)",
                         lock_text, re.M):
        extras = ",".join(sorted(e.strip() for e in m.group(2)[1:-1].split(","))) if m.group(2) else ""
        key = canonicalize_name(m.group(1)) + (f"[{extras}]" if extras else "")
        out[key] = (m.group(3), m.group(4))
    return out


def needed(lock_text: str) -> dict[str, str]:
    """``name[extras]`` -> the package that asks for it, for every extra requirement of the installed pins."""
    pins = pinned(lock_text)
    out: dict[str, str] = {}
    for key in pins:
        name, _, extra = key.partition("[")
        try:
            dist = metadata.distribution(name)
        except metadata.PackageNotFoundError:
            continue  # not for this platform
        for text in dist.requires or []:
            req = Requirement(text)
            if not req.extras:
                continue
            env = {"extra": extra.rstrip("]").split(",")[0] if extra else ""}
            if req.marker is not None and not req.marker.evaluate(env):
                continue
            out[canonicalize_name(req.name) + "[" + ",".join(sorted(req.extras)) + "]"] = name
    return out


def missing_lines(lock_text: str) -> list[str]:
    """Lock entries to add: each extra requirement pinned to its base package's version and hashes."""
    pins = pinned(lock_text)
    lines = []
    for key, via in sorted(needed(lock_text).items()):
        base = key.partition("[")[0]
        if key in pins or base not in pins:
            continue
        version, hashes = pins[base]
        lines.append(f"{key}=={version} \\\n{hashes.rstrip().rstrip(chr(92)).rstrip()}\n    # via {via}\n")
    return lines


def main(path: str) -> int:
    lock = Path(path)
    lines = missing_lines(lock.read_text())
    if lines:
        tmp = lock.with_suffix(".tmp")
        tmp.write_text(lock.read_text() + "".join(lines))
        tmp.replace(lock)
    print(f"{path}: {len(lines)} extra requirement(s) pinned" + "".join(f"\n  {x.split()[0]}" for x in lines))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "environment.lock"))
