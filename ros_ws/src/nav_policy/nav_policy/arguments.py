"""Argument helpers shared by the ``gwnav policy`` commands (:mod:`.cli`, :mod:`.evaluation_cli`)."""
from __future__ import annotations

import argparse
import functools
import math
import sys
from pathlib import Path


def cli_errors(func):
    """Bad input (a ValueError, KeyError or missing file anywhere below) -> one line on stderr, exit 2."""
    @functools.wraps(func)
    def wrapper(args) -> int:
        try:
            return func(args)
        except (ValueError, KeyError, FileNotFoundError) as exc:
            msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
            print(f'gwnav: error: {str(msg).strip().splitlines()[0] if str(msg).strip() else type(exc).__name__}',
                  file=sys.stderr)
            return 2
    return wrapper


def positive_int(text: str) -> int:
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f'must be >= 1, got {v}')
    return v


def nonneg_int(text: str) -> int:
    v = int(text)
    if v < 0:
        raise ValueError(f'must be >= 0, got {v}')
    return v


def check_finite(args, *names: str) -> None:
    """ValueError naming the option when one of the float options ``names`` (dests; each value of an ``nargs``
    list) is NaN or infinite: checked before the command starts, whether or not the option is used then."""
    for name in names:
        value = getattr(args, name, None)
        for v in value if isinstance(value, (list, tuple)) else [value]:
            if v is not None and not math.isfinite(v):
                raise ValueError(f'--{name.replace("_", "-")} must be a finite number, got {v}')


def check_file(path: str | None, option: str) -> None:
    """ValueError naming ``option`` when ``path`` is given but is not an existing file (a folder or nothing)."""
    if path is None:
        return
    p = Path(path)
    if p.is_dir():
        raise ValueError(f'{option} {path}: is a folder, not a file')
    if not p.is_file():
        raise ValueError(f'{option} {path}: no such file')
