"""Named scenes: an anatomy, its motion and the matching wire (used by bench, verify, CLI and the node).

``ybif``: the 4 mm Y bifurcation with +-35 degree branches; moving: a smooth sway and bend (a few mm, 1 s).
``heart``: the CT coronary tree; moving: the beating-heart field (1 s, ~12 % volume change).
``liver``: the CT hepatic venous tree; moving: the breathing field (4 s, ~8.7 mm mean displacement).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from guidewire_sim.core.anatomy.motion import FieldMotion, SeparableField, StaticMotion
from guidewire_sim.core.anatomy.tree import VesselTree
from guidewire_sim.core.physics.wire import HEART_WIRE, LIVER_WIRE, GuidewireConfig

SCENES = ('ybif', 'heart', 'liver')


class SwayField(SeparableField):
    """Smooth periodic sway and bend of a small tree (paper II-A.3's continuous variation, as a field).

    u(x, t) = sin(w t) A_x g(x) e_x + cos(w t) A_y g(x) e_y, g = ((z - z0) / L)^2 smooth in space,
    so the root barely moves and the outlets swing by up to ``amplitude_mm`` (C-infinity in space and time)."""

    def __init__(self, z0_mm: float, length_mm: float, amplitude_mm: float = 3.0, period_s: float = 1.0) -> None:
        self.z0, self.length, self.amp, self.period = z0_mm, length_mm, amplitude_mm, period_s
        self.max_displacement_mm = amplitude_mm * math.sqrt(2.0)

    def modes(self, points: np.ndarray) -> np.ndarray:
        g = np.clip((points[:, 2] - self.z0) / self.length, 0.0, None) ** 2
        m = np.zeros((2, len(points), 3))
        m[0, :, 0] = self.amp * g
        m[1, :, 1] = 0.5 * self.amp * g
        return m

    def weights(self, t_s: float) -> np.ndarray:
        w = 2 * math.pi * t_s / self.period
        return np.array([math.sin(w), math.sin(w + 0.7)])

    @property
    def weight_bounds(self) -> np.ndarray:
        return np.ones(2)


@dataclass(frozen=True)
class Scene:
    name: str
    tree: VesselTree
    motion: object
    wire: GuidewireConfig
    moving: bool


def build_tree(name: str, seed: int = 0) -> VesselTree:
    """A named anatomy (:data:`SCENES`) or a ``guidewire-anatomy/1`` file path."""
    if name == 'ybif':
        from guidewire_sim.core.anatomy.procedural import ybif_tree
        return ybif_tree(35.0, 4.0)
    if name in ('heart', 'liver'):
        from guidewire_sim.core.anatomy.ct_trees import build_anatomy  # loads the CT: import lazily
        return build_anatomy(name, seed)
    if name.endswith('.json'):
        return VesselTree.load(name)
    raise KeyError(f'unknown anatomy {name!r}; choose from {SCENES} or a .json file')


#: vessel motion kinds, and the one each named scene moves with
MOTIONS = ('none', 'sway', 'heart', 'breathing')
SCENE_MOTION = {'ybif': 'sway', 'heart': 'heart', 'liver': 'breathing'}


def make_motion(tree: VesselTree, kind: str):
    """A TreeMotion of ``tree``: static, the Y sway, the beating-heart or the breathing field."""
    if kind == 'none':
        return StaticMotion(tree)
    if kind == 'sway':
        pts = tree.all_points()
        z0 = float(tree.insertion.point[2])
        field = SwayField(z0, float(pts[:, 2].max() - z0))
    elif kind == 'heart':
        from guidewire_sim.core.anatomy.motion_models import BeatingHeartField
        field = BeatingHeartField.from_ct()
    elif kind == 'breathing':
        from guidewire_sim.core.anatomy.motion_models import BreathingField
        field = BreathingField.from_ct()
    else:
        raise KeyError(f'unknown motion {kind!r}; choose from {MOTIONS}')
    return FieldMotion(tree, field)


def build_scene(name: str, moving: bool = True, seed: int = 0, tree: VesselTree | None = None) -> Scene:
    """The named scene, static or moving with its own motion model."""
    tree = tree or build_tree(name, seed)
    wire = LIVER_WIRE if name == 'liver' else HEART_WIRE
    kind = SCENE_MOTION.get(name, 'none') if moving else 'none'
    if moving and kind == 'none':
        raise KeyError(f'no motion model for scene {name!r}')
    return Scene(name, tree, make_motion(tree, kind), wire, moving)
