"""numba's ``njit``, typed, and the set-up every compiled kernel needs before it is decorated.

Importing this module points numba's disk cache at :func:`uvd.jitcache.cache_dir` (one
folder per version of every kernel file) and puts OpenMP first among the threading layers
(thread-safe: selection may run in a worker thread; and no warning about an old TBB that
another package ships). Every kernel file decorates with :func:`njit` from here, so the
set-up always comes first and type checkers see each kernel's own signature.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba as nb

from uvd.jitcache import configure as _configure_cache

_configure_cache()
_config: Any = nb.config  # (numba's config module sets its attributes at run time)
_config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]

F = TypeVar("F", bound=Callable[..., Any])


def njit(**options: Any) -> Callable[[F], F]:
    """``numba.njit(**options)`` as a decorator that keeps the function's type (the options
    are passed as they are: ``cache``, ``nogil``, ``parallel``, ``inline``, ...)."""
    return cast(Callable[[F], F], nb.njit(**options))
