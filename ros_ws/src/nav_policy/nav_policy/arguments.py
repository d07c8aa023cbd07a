"""Argument helpers shared by the ``gwnav policy`` commands (:mod:`.cli`, :mod:`.evaluation_cli`)."""
from __future__ import annotations

import argparse
import functools
import sys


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
