"""Checks of parsed command-line options that every package's CLI shares (no ROS, no numpy)."""
from __future__ import annotations

import math


def nonfinite_option(args, *names: str) -> str | None:
    """The one-line reason when one of the float options ``names`` (argparse dests; each value of an ``nargs``
    list) of ``args`` is NaN or infinite, else None: checked before a command starts, used or not."""
    for name in names:
        value = getattr(args, name, None)
        for v in value if isinstance(value, (list, tuple)) else [value]:
            if v is not None and not math.isfinite(v):
                return f'--{name.replace("_", "-")} must be a finite number, got {v}'
    return None
