"""The compiled kernels' cache folder follows every kernel file, not just a function's own."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

import uvd.jitcache as jc

pytestmark = pytest.mark.fast


def test_cache_folder_changes_with_any_kernel_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    for name in jc.KERNEL_FILES:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(Path(jc.__file__).resolve().parents[1] / name, tmp_path / name)
    monkeypatch.setattr(jc, "_ROOT", tmp_path)
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    first = jc.cache_dir()
    assert first == jc.cache_dir() and first.parent == tmp_path / ".cache" / "numba"
    # a change in the callee's file only (the case numba's own keys miss)
    with open(tmp_path / "selection/kernels.py", "a") as f:
        f.write("\n# changed\n")
    second = jc.cache_dir()
    assert second != first
    # configure() points numba there and removes the older folder
    import numba

    first.mkdir(parents=True)
    before = numba.config.CACHE_DIR
    try:
        jc.configure()
        assert numba.config.CACHE_DIR == str(second) and not first.exists()
    finally:
        numba.config.CACHE_DIR = before


def test_every_file_with_compiled_kernels_is_in_the_digest() -> None:
    # a kernel file left out of KERNEL_FILES would keep stale machine code after a change
    root = Path(jc.__file__).resolve().parents[1]
    users = {
        str(p.relative_to(root))
        for pkg in ("uvd", "perception", "selection", "planning", "drivers", "app")
        for p in (root / pkg).rglob("*.py")
        if "from uvd.jit import" in p.read_text() or p.name == "jit.py"
    }
    assert users <= set(jc.KERNEL_FILES), sorted(users - set(jc.KERNEL_FILES))
