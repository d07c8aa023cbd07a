"""Named scenes: an anatomy, its motion and the matching wire (used by bench, verify, CLI and the node).

``ybif``: the 4 mm Y bifurcation with +-35 degree branches; moving: a smooth sway and bend (a few mm, 1 s).
``heart``: the CT coronary tree; moving: the beating-heart field (1 s, ~12 % volume change).
``liver``: the CT hepatic venous tree; moving: the breathing field (4 s, ~8.7 mm mean displacement).

:func:`choose_wire` is the one place that picks a scene's guidewire (sim, policy evaluation and the nodes).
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
    wire_name: str = 'heart'   # key of :data:`WIRES`


#: the paper's two wires (section III), by name
WIRES = {'heart': HEART_WIRE, 'liver': LIVER_WIRE}
#: the wire of each named scene (the Y has the heart wire's 4 mm training vessels)
SCENE_WIRE = {'ybif': 'heart', 'heart': 'heart', 'liver': 'liver'}


def tip_reach_mm(wire: GuidewireConfig) -> float:
    """How far the end of the unloaded pre-curved tip stands off the shaft's axis: (1 - cos(k L)) / k for a
    tip of length L and curvature k (heart wire 3.00 mm, liver wire 4.30 mm)."""
    k, length = wire.tip_curvature_per_mm, wire.tip_length_mm
    if k == 0.0:
        return 0.0
    return (1.0 - math.cos(k * length)) / k


def root_diameter_mm(tree: VesselTree) -> float:
    """The vessel diameter at the insertion point (in the root branch)."""
    root = next(b.id for b in tree.branches if b.parent is None)
    return 2.0 * tree.closest(np.asarray(tree.insertion.point, float), [root]).radius_mm


def wire_for_diameter(diameter_mm: float) -> str:
    """The wire with the largest tip reach (:func:`tip_reach_mm`) that still fits across a vessel of
    ``diameter_mm`` (as a clinician takes the larger J for the larger vein); the smallest if none fits.
    With the two wires: the heart wire up to 4.30 mm (the liver tip's reach), the liver wire above."""
    by_reach = sorted(WIRES, key=lambda n: tip_reach_mm(WIRES[n]))
    fitting = [n for n in by_reach if tip_reach_mm(WIRES[n]) <= diameter_mm]
    return fitting[-1] if fitting else by_reach[0]


def choose_wire(anatomy: str, tree: VesselTree | None = None, wire: str | None = None) -> tuple[str, str]:
    """``(wire name, why)`` for a scene: ``wire`` when given (``heart`` | ``liver``; ``None``/``'auto'``:
    choose); a named scene its own (:data:`SCENE_WIRE`); any other anatomy (a ``guidewire-anatomy/1`` file,
    ``tree`` needed) by its root diameter (:func:`wire_for_diameter`). ``WIRES[name]`` is the config."""
    if wire not in (None, '', 'auto'):
        if wire not in WIRES:
            raise KeyError(f'unknown wire {wire!r}; choose from {sorted(WIRES)} or auto')
        return wire, 'chosen'
    if anatomy in SCENE_WIRE:
        return SCENE_WIRE[anatomy], f'the {anatomy} scene\'s wire'
    if tree is None:
        raise ValueError(f'choose_wire needs the tree of anatomy {anatomy!r} to choose by its root diameter')
    d = root_diameter_mm(tree)
    name = wire_for_diameter(d)
    return name, f'root diameter {d:.2f} mm'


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


def build_scene(name: str, moving: bool = True, seed: int = 0, tree: VesselTree | None = None,
                wire: str | None = None) -> Scene:
    """The named scene (or a ``guidewire-anatomy/1`` file, static), static or moving with its own motion
    model, with its wire (:func:`choose_wire`; ``wire`` overrides)."""
    tree = tree or build_tree(name, seed)
    wire_name, _ = choose_wire(name, tree, wire)
    kind = SCENE_MOTION.get(name, 'none') if moving else 'none'
    if moving and kind == 'none':
        raise KeyError(f'no motion model for scene {name!r}')
    return Scene(name, tree, make_motion(tree, kind), WIRES[wire_name], moving, wire_name)
