"""Compiled kernels of the closed loop: plain functions over floats and float arrays.

Each stage of a tick is a function here, written once: the Pacejka curve, the plant and its
RK4 step, the ideal tractor (:mod:`.physics`); the sensor channels, the actuators and the
driver's rate limiter (:mod:`.sensing`); the super-twisting estimator, the cancelling and
sampled-data laws and the limiter (:mod:`.control`); the tick that chains them, the metrics'
running sums, a block of ticks of one vehicle and the same block over ``N`` vehicles in
parallel (:mod:`.loop`). The index of every value of the flat arrays is in :mod:`.layout`.
Records, validation and random draws stay in the thin Python functions that call the kernels
(:mod:`..engine`); a kernel only does arithmetic and fills the arrays it is given.

The functions are compiled with numba (``njit(cache=True)``: once, cached on disk next to the
sources). numba's cache does not see a change in a function another file defines, so the
cache is cleared whenever any source of this package changes (:func:`_fresh_cache`). The
same sources, imported as ``…kernels_python`` (:func:`python_twin`), run uncompiled: the
debugging engine, tested against the compiled one.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
from types import ModuleType

_HERE = os.path.dirname(os.path.abspath(__file__))


def _fresh_cache() -> None:
    """Drop numba's cached machine code when the package's sources changed since it was
    written (a stamp of their hash sits with the cache)."""
    digest = hashlib.sha256()
    for name in sorted(os.listdir(_HERE)):
        if name.endswith('.py'):
            with open(os.path.join(_HERE, name), 'rb') as fh:
                digest.update(name.encode() + fh.read())
    cache = os.path.join(_HERE, '__pycache__')
    stamp = os.path.join(cache, 'kernels.sources')
    try:
        with open(stamp, encoding='ascii') as fh:
            if fh.read() == digest.hexdigest():
                return
    except OSError:
        pass
    try:
        os.makedirs(cache, exist_ok=True)
        for name in os.listdir(cache):
            if name.endswith(('.nbi', '.nbc')):
                os.remove(os.path.join(cache, name))
        with open(stamp, 'w', encoding='ascii') as fh:
            fh.write(digest.hexdigest())
    except OSError:
        pass  # a read-only install keeps whatever cache it shipped with


if '.kernels_python' not in __name__:
    _fresh_cache()

from .layout import *  # noqa: E402,F401,F403  (the layouts, as K.<NAME>)
from .loop import advance, advance_batch, tick  # noqa: E402,F401
from .physics import plant_step, reference_step, tire_force  # noqa: E402,F401
from .sensing import rate_limit  # noqa: E402,F401


def cache_present() -> bool:
    """Whether compiled code of the closed loop is cached on disk."""
    cache = os.path.join(_HERE, '__pycache__')
    try:
        return any(
            n.startswith('loop.advance_batch') and n.endswith('.nbc') for n in os.listdir(cache)
        )
    except OSError:
        return False


def python_twin() -> ModuleType:
    """This package's functions uncompiled (the same sources imported as
    ``…kernels_python``)."""
    name = __name__ + '_python'
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(
        name, os.path.join(_HERE, '__init__.py'), submodule_search_locations=[_HERE]
    )
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod
