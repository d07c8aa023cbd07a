"""The two real-CT test anatomies (paper III-A heart, III-B liver) and a name -> tree lookup.

The builders live in :mod:`.liver_anatomy` and :mod:`.heart_anatomy` (shared growth helpers in
:mod:`.anatomy_growth`); this module is the public entry point.
"""
from __future__ import annotations

import math

import numpy as np

from guidewire_sim.core.anatomy import ANATOMY_NAMES  # the names build_anatomy accepts
from guidewire_sim.core.anatomy.heart import HeartConfig, build_heart, validate_heart
from guidewire_sim.core.anatomy.liver import LiverConfig, build_liver, validate_liver
from guidewire_sim.core.anatomy.tree import AnatomyError, Branch, Insertion, Target, VesselTree

__all__ = ['ANATOMY_NAMES', 'HeartConfig', 'LiverConfig', 'build_anatomy', 'build_heart', 'build_liver',
           'fallback_ybif', 'validate_heart', 'validate_liver']


def fallback_ybif(angle_deg: float = 35.0, diameter_mm: float = 4.0, length_mm: float = 40.0) -> VesselTree:
    """A straight Y: root along -z from (0, 0, 0), two branches at +-``angle_deg`` in the x-z plane.

    Used when :mod:`guidewire_sim.core.anatomy.procedural` (``ybif_tree``) is not available. Targets T1 and
    T2 lie 5 mm before the ends of branches 1 and 2; points every 1 mm.
    """
    r = diameter_mm / 2.0
    n = int(round(length_mm)) + 1
    s = np.linspace(0.0, length_mm, n)
    root = np.stack([np.zeros(n), np.zeros(n), -s], axis=1)
    branches = [Branch(0, None, root, r)]
    a = math.radians(angle_deg)
    for bid, sign in ((1, 1.0), (2, -1.0)):
        d = np.array([sign * math.sin(a), 0.0, -math.cos(a)])
        branches.append(Branch(bid, 0, root[-1] + s[:, None] * d, r))
    targets = tuple(Target(f'T{b.id}', b.id, b.points[-1] - 5.0 * (b.points[-1] - b.points[-2]))
                    for b in branches[1:])
    return VesselTree('ybif', Insertion(root[2], [0.0, 0.0, -1.0]), tuple(branches), targets)


def build_anatomy(name: str, seed: int = 0) -> VesselTree:
    """Tree for ``name`` in :data:`ANATOMY_NAMES` (``seed`` is ignored by the deterministic ``ybif``)."""
    if name == 'heart':
        return build_heart(seed)
    if name == 'liver':
        return build_liver(seed)
    if name == 'ybif':
        try:
            from guidewire_sim.core.anatomy.procedural import ybif_tree
        except ImportError:
            return fallback_ybif()
        return ybif_tree(angle_deg=35.0, diameter_mm=4.0)
    raise AnatomyError(f'unknown anatomy {name!r}; choose one of {", ".join(ANATOMY_NAMES)}')
