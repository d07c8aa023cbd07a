"""Argument helpers shared by the ``gwnav policy`` commands (:mod:`.cli`, :mod:`.evaluation_cli`)."""
from __future__ import annotations

import argparse
import functools
import sys
from pathlib import Path

from guidewire_common.core.cli_checks import nonfinite_option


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
    """ValueError naming the option when one of the float options ``names`` is NaN or infinite
    (:func:`guidewire_common.core.cli_checks.nonfinite_option`)."""
    bad = nonfinite_option(args, *names)
    if bad is not None:
        raise ValueError(bad)


def check_file(path: str | None, option: str) -> None:
    """ValueError naming ``option`` when ``path`` is given but is not an existing file (a folder or nothing)."""
    if path is None:
        return
    p = Path(path)
    if p.is_dir():
        raise ValueError(f'{option} {path}: is a folder, not a file')
    if not p.is_file():
        raise ValueError(f'{option} {path}: no such file')
