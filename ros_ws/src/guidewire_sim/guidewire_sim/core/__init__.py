"""ROS-free core of guidewire_sim (numpy/numba only; never imports rclpy or message types).

Numba caches compiled kernels on disk, but it only notices changes to the file a function is defined in, not
to the kernels it calls from other files: after an edit of ``physics/rod_kernels.py`` the cached ``rod_solver``
kernels would silently keep the old code. So the cache lives in a folder keyed by a hash of every kernel
source (under ``$XDG_CACHE_HOME/gwnav``, default ``~/.cache/gwnav``), unless ``NUMBA_CACHE_DIR`` is set.
"""
from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

_KERNEL_SOURCES = ('physics/rod_kernels.py', 'physics/rod_solver.py', 'physics/step_kernels.py')


#: the numba cache folder this module chose (None: the user's own ``NUMBA_CACHE_DIR`` was kept)
NUMBA_CACHE_DIR: str | None = None


def _configure_numba_cache() -> None:
    global NUMBA_CACHE_DIR
    if os.environ.get('NUMBA_CACHE_DIR') and not os.environ.get('GWNAV_NUMBA_CACHE_DIR_SET'):
        return
    here = Path(__file__).resolve().parent
    digest = hashlib.sha1(b''.join((here / name).read_bytes() for name in _KERNEL_SOURCES)).hexdigest()[:16]
    base = Path(os.environ.get('XDG_CACHE_HOME') or Path.home() / '.cache') / 'gwnav' / f'numba-{digest}'
    NUMBA_CACHE_DIR = str(base)
    # numba reads the variable when it is imported (not imported here: that takes ~0.4 s); child processes
    # inherit it, marked as ours (not the user's), so they compute their own
    os.environ['NUMBA_CACHE_DIR'] = NUMBA_CACHE_DIR
    os.environ['GWNAV_NUMBA_CACHE_DIR_SET'] = '1'
    if 'numba' in sys.modules:      # already imported: its config was read, set it there
        sys.modules['numba'].config.CACHE_DIR = NUMBA_CACHE_DIR


_configure_numba_cache()
