"""Shared output helpers of the reliability commands: one-line errors, JSON conversion, atomic file writes."""
from __future__ import annotations

import json
import math
import os
import sys
import tempfile
from pathlib import Path


def error(msg: str) -> int:
    print(f'gwnav: error: {msg}', file=sys.stderr)
    return 2


def jsonable(obj):
    """Plain JSON types (numpy scalars/arrays converted; non-finite floats as strings, so the JSON is strict)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if hasattr(obj, 'tolist'):
        return jsonable(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return repr(obj)
    return obj


def check_out_path(path: str | None) -> str | None:
    """None when ``path`` can be written (its folder exists, it is not a folder), else the one-line reason."""
    if path is None:
        return None
    p = Path(path)
    if p.is_dir():
        return f'--out {path}: is a directory'
    if not p.parent.is_dir():
        return f'--out {path}: folder {p.parent} does not exist'
    if not os.access(p.parent, os.W_OK):
        return f'--out {path}: folder {p.parent} is not writable'
    return None


def write_json_atomic(path: str, obj) -> None:
    """Write ``obj`` as JSON to ``path`` through a temporary file in the same folder (never half-written)."""
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f'.{p.name}.', suffix='.tmp', dir=p.parent)
    try:
        with os.fdopen(fd, 'w') as fh:
            json.dump(jsonable(obj), fh, indent=1)
            fh.write('\n')
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
