"""ROS-free core of guidewire_sim (numpy/numba only; never imports rclpy or message types).

Numba caches compiled kernels on disk, but it only notices changes to the file a function is defined in, not
to the kernels it calls from other files: after an edit of ``physics/rod_kernels.py`` the cached ``rod_solver``
kernels would silently keep the old code. So the cache lives in a folder keyed by a hash of every kernel
source (under ``$XDG_CACHE_HOME/gwnav``, default ``~/.cache/gwnav``), unless ``NUMBA_CACHE_DIR`` is set.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

_KERNEL_SOURCES = ('physics/rod_kernels.py', 'physics/rod_solver.py', 'physics/step_kernels.py')


def _configure_numba_cache() -> None:
    if os.environ.get('NUMBA_CACHE_DIR'):
        return
    here = Path(__file__).resolve().parent
    digest = hashlib.sha1(b''.join((here / name).read_bytes() for name in _KERNEL_SOURCES)).hexdigest()[:16]
    base = Path(os.environ.get('XDG_CACHE_HOME') or Path.home() / '.cache') / 'gwnav' / f'numba-{digest}'
    import numba
    numba.config.CACHE_DIR = str(base)


_configure_numba_cache()
