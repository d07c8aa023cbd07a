"""The wire choice of scenes (issue 35): one function, the named scenes keep their wires, files by diameter."""
from __future__ import annotations

import math

import pytest

from guidewire_sim.core.anatomy.procedural import ybif_tree
from guidewire_sim.core.physics.wire import HEART_WIRE, LIVER_WIRE
from guidewire_sim.core.scenes import (
    SCENE_WIRE,
    WIRES,
    build_scene,
    choose_wire,
    root_diameter_mm,
    tip_reach_mm,
    wire_for_diameter,
)

pytestmark = pytest.mark.unit


def test_tip_reach_of_the_two_wires():
    assert tip_reach_mm(HEART_WIRE) == pytest.approx((1 - math.cos(4.5 * 0.38)) / 0.38)
    assert tip_reach_mm(HEART_WIRE) == pytest.approx(3.00, abs=0.01)
    assert tip_reach_mm(LIVER_WIRE) == pytest.approx(4.30, abs=0.01)


@pytest.mark.parametrize('diameter, wire', [(2.0, 'heart'), (3.8, 'heart'), (4.0, 'heart'), (4.29, 'heart'),
                                            (4.31, 'liver'), (7.0, 'liver'), (12.0, 'liver')])
def test_wire_for_diameter(diameter, wire):
    assert wire_for_diameter(diameter) == wire


def test_named_scenes_keep_their_wires_whatever_the_tree():
    assert SCENE_WIRE == {'ybif': 'heart', 'heart': 'heart', 'liver': 'liver'}
    big = ybif_tree(35.0, 7.0)
    for name, wire in SCENE_WIRE.items():
        assert choose_wire(name, big)[0] == wire
        assert choose_wire(name)[0] == wire


def test_explicit_wire_overrides_and_unknown_is_refused():
    assert choose_wire('liver', wire='heart') == ('heart', 'chosen')
    assert choose_wire('x.json', ybif_tree(35.0, 7.0), wire='auto')[0] == 'liver'
    with pytest.raises(KeyError):
        choose_wire('ybif', wire='cardiac')
    with pytest.raises(ValueError):
        choose_wire('x.json')


def test_file_anatomy_by_root_diameter():
    small, large = ybif_tree(35.0, 4.0), ybif_tree(35.0, 7.0)
    assert root_diameter_mm(small) == pytest.approx(4.0)
    assert root_diameter_mm(large) == pytest.approx(7.0)
    assert choose_wire('small.json', small) == ('heart', 'root diameter 4.00 mm')
    assert choose_wire('large.json', large) == ('liver', 'root diameter 7.00 mm')
    scene = build_scene('large.json', moving=False, tree=large)
    assert scene.wire is LIVER_WIRE and scene.wire_name == 'liver'


def test_ybif_scene_wire_is_unchanged():
    for moving in (False, True):
        scene = build_scene('ybif', moving=moving)
        assert scene.wire is HEART_WIRE and scene.wire_name == 'heart'
    assert build_scene('ybif', moving=False, wire='liver').wire is WIRES['liver']


def test_ct_scenes_wires_are_unchanged_and_agree_with_the_diameter_rule():
    """Table I's wires: heart (3.8 mm root) the heart wire, liver (7 mm root) the liver wire."""
    for name, wire in (('heart', HEART_WIRE), ('liver', LIVER_WIRE)):
        scene = build_scene(name, moving=False)
        assert scene.wire is wire
        assert wire_for_diameter(root_diameter_mm(scene.tree)) == scene.wire_name
