"""The decorators of the kernels: numba's, or none for the uncompiled twin.

A module of this package is compiled when imported under its own name and left as plain
Python when imported under ``…kernels_python`` (:func:`..python_twin`): one source, two
engines.
"""

from __future__ import annotations

from typing import Any, Callable


def decorators(module: str) -> tuple[Callable[[Any], Any], Callable[[Any], Any], Any]:
    """``(kernel, parallel_kernel, prange)`` for the module named ``module``."""
    if '.kernels_python' in module:

        def plain(fn: Any) -> Any:
            return fn

        return plain, plain, range
    from numba import njit, prange

    def kernel(fn: Any) -> Any:
        """Compile ``fn`` (nopython, cached on disk; no fastmath: IEEE results)."""
        return njit(cache=True, nogil=True)(fn)

    def parallel_kernel(fn: Any) -> Any:
        return njit(cache=True, nogil=True, parallel=True)(fn)

    return kernel, parallel_kernel, prange
