"""Where numba keeps the compiled kernels: one folder per version of the kernels' sources.

numba keys its disk cache by each function's own file, so a kernel that calls one defined in
another file (the dose kernel and selection's kernels call the cell grid of
:mod:`uvd.cellgrid`) keeps stale machine code when
only the callee's file changes: after such a change a developer's machine ran the old code
while a fresh clone compiled the new one (and failed). Here the cache folder is named by a
digest of every kernel file and numba's version, so any change to any of them starts a
fresh folder; older folders are removed. ``NUMBA_CACHE_DIR``, when set, is left alone, and
where the folder cannot be written numba falls back to its own places.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path
from typing import Any

#: every file with numba kernels (and the decorator's), relative to the project root
KERNEL_FILES = (
    "uvd/jit.py",
    "uvd/cellgrid.py",
    "selection/kernels.py",
    "planning/fk_kernel.py",
    "planning/dose_kernel.py",
    "planning/tsp_kernel.py",
    "uvd/lamp_rule.py",
    "app/coverage_kernel.py",
)

_ROOT = Path(__file__).resolve().parents[1]


def cache_dir() -> Path:
    """The folder for the kernels as they are now (``.cache/numba/<digest>`` in the project)."""
    import numba

    h = hashlib.sha256(numba.__version__.encode())
    for name in KERNEL_FILES:
        p = _ROOT / name
        h.update(name.encode())
        h.update(p.read_bytes() if p.is_file() else b"")
    return _ROOT / ".cache" / "numba" / h.hexdigest()[:16]


def configure() -> None:
    """Point numba's cache at :func:`cache_dir` (call before any kernel is decorated:
    :mod:`uvd.jit` does, on import)."""
    import numba

    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    d = cache_dir()
    config: Any = numba.config  # (numba's config module sets its attributes at run time)
    config.CACHE_DIR = str(d)
    if d.parent.is_dir():
        for old in d.parent.iterdir():
            if old.is_dir() and old.name != d.name:
                shutil.rmtree(old, ignore_errors=True)
