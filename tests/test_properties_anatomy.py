"""Property-based tests (hypothesis) of the anatomy JSON loader's input boundary (``VesselTree.from_dict`` /
``VesselTree.load``): a valid tree with one random defect (malformed structure, wrong types, NaN/Inf, negative
radius, a child off its parent, an unknown target branch, cycles, duplicate ids, ...) either loads into exactly the
tree the file describes or raises ``AnatomyError``; never another exception, never a silently different tree.

Ids, parents and target branches that are not JSON integers (a string, NaN, infinity, 1.5, true/false) were once
mishandled (a ValueError or OverflowError, or silently coerced: true read as 1, 1.5 truncated); the random test
covers them and :func:`test_a_non_integer_id_raises_anatomy_error` pins each one alone."""
from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from guidewire_sim.core.anatomy.tree import AnatomyError, VesselTree

pytestmark = pytest.mark.unit
SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def valid_trees(draw) -> dict:
    """A valid ``guidewire-anatomy/1`` dict: a straight root along z and 0-3 straight children off it."""
    n_root = draw(st.integers(3, 8))
    step = draw(st.floats(1.0, 10.0))
    root = [[0.0, 0.0, step * k] for k in range(n_root)]
    radius = draw(st.floats(0.5, 5.0))
    branches = [{'id': 0, 'parent': None, 'points': root, 'radius': radius}]
    targets = []
    for i in range(1, draw(st.integers(0, 3)) + 1):
        k = draw(st.integers(1, n_root - 1))
        angle = draw(st.floats(0.2, 3.0))
        start = root[k]
        pts = [[start[0] + j * 3.0 * math.cos(angle), start[1] + j * 3.0 * math.sin(angle), start[2] + j * 1.0]
               for j in range(draw(st.integers(2, 6)))]
        rad = draw(st.one_of(st.floats(0.3, 3.0), st.just([1.0] * len(pts))))
        branches.append({'id': i, 'parent': 0, 'points': pts, 'radius': rad})
        targets.append({'name': f'T{i}', 'branch': i, 'point': pts[-1]})
    return {'format': 'guidewire-anatomy/1', 'name': draw(st.text(min_size=1, max_size=8)),
            'insertion': {'point': root[0], 'direction': [0.0, 0.0, 1.0]}, 'branches': branches, 'targets': targets}


BAD_NUMBERS = (math.nan, math.inf, -math.inf)
BAD_VALUES = (None, 'abc', [], {}, True, [1.0, 2.0], [[1.0, 2.0, 3.0]], -1.0, 0.0, 1e308)


def _mutations(d: dict):
    """(kind, function that mutates a copy of ``d`` in place) for the defects of the module doc."""
    nb = len(d['branches'])
    out = [
        ('not an object', None),
        ('wrong format', lambda x: x.update(format='guidewire-anatomy/2')),
        ('missing name', lambda x: x.pop('name')),
        ('missing insertion', lambda x: x.pop('insertion')),
        ('missing branches', lambda x: x.pop('branches')),
        ('no branches', lambda x: x.update(branches=[])),
        ('branches not a list', lambda x: x.update(branches=7)),
        ('targets not a list', lambda x: x.update(targets=3)),
        ('insertion not an object', lambda x: x.update(insertion=[0, 0, 0])),
        ('insertion direction zero', lambda x: x['insertion'].update(direction=[0.0, 0.0, 0.0])),
        ('insertion off the root', lambda x: x['insertion'].update(point=[50.0, 0.0, 0.0])),
        ('duplicate target names', lambda x: x['targets'].extend(copy.deepcopy(x['targets'][:1]))),
    ]
    for b in range(nb):
        out += [
            (f'branch {b} missing points', lambda x, b=b: x['branches'][b].pop('points')),
            (f'branch {b} one point', lambda x, b=b: x['branches'][b].update(points=x['branches'][b]['points'][:1])),
            (f'branch {b} ragged points', lambda x, b=b: x['branches'][b]['points'][1].pop()),
            (f'branch {b} repeated point', lambda x, b=b: x['branches'][b]['points'].insert(
                1, list(x['branches'][b]['points'][0]))),
            (f'branch {b} negative radius', lambda x, b=b: x['branches'][b].update(radius=-1.0)),
            (f'branch {b} zero radius', lambda x, b=b: x['branches'][b].update(radius=0.0)),
            (f'branch {b} radius list too short', lambda x, b=b: x['branches'][b].update(radius=[1.0])),
            (f'branch {b} id is a string', lambda x, b=b: x['branches'][b].update(id='0')),
            (f'branch {b} id=True', lambda x, b=b: x['branches'][b].update(id=True)),
            (f'branch {b} parent=False', lambda x, b=b: x['branches'][b].update(parent=False)),
            (f'branch {b} id=1.0', lambda x, b=b: x['branches'][b].update(id=float(x['branches'][b]['id']))),
            (f'branch {b} not an object', lambda x, b=b: x['branches'].__setitem__(b, [1, 2])),
            (f'branch {b} parent itself', lambda x, b=b: x['branches'][b].update(parent=x['branches'][b]['id'])),
        ]
        for v in BAD_NUMBERS:
            out.append((f'branch {b} point {v}', lambda x, b=b, v=v: x['branches'][b]['points'][-1].__setitem__(1, v)))
            out.append((f'branch {b} radius {v}', lambda x, b=b, v=v: x['branches'][b].update(radius=v)))
        for v in BAD_VALUES:
            out.append((f'branch {b} points={v!r:.20}', lambda x, b=b, v=v: x['branches'][b].update(points=v)))
            out.append((f'branch {b} radius={v!r:.20}', lambda x, b=b, v=v: x['branches'][b].update(radius=v)))
        if b:
            out += [
                (f'branch {b} detached from its parent', lambda x, b=b: [p.__setitem__(0, p[0] + 40.0)
                                                                         for p in x['branches'][b]['points']]),
                (f'branch {b} parent missing', lambda x, b=b: x['branches'][b].update(parent=99)),
                (f'branch {b} second root', lambda x, b=b: x['branches'][b].update(parent=None)),
                (f'branch {b} duplicate id', lambda x, b=b: x['branches'][b].update(id=0)),
            ]
    for t in range(len(d['targets'])):
        out += [
            (f'target {t} unknown branch', lambda x, t=t: x['targets'][t].update(branch=99)),
            (f'target {t} outside its vessel', lambda x, t=t: x['targets'][t]['point'].__setitem__(0, 500.0)),
            (f'target {t} missing point', lambda x, t=t: x['targets'][t].pop('point')),
            (f'target {t} point NaN', lambda x, t=t: x['targets'][t]['point'].__setitem__(2, math.nan)),
            (f'target {t} branch null', lambda x, t=t: x['targets'][t].update(branch=None)),
        ]
        for v in ('abc', math.nan, math.inf, 1.5, True):
            out.append((f'target {t} branch={v!r}', lambda x, t=t, v=v: x['targets'][t].update(branch=v)))
    return out


def _same_tree(tree: VesselTree, d: dict) -> None:
    """The loaded tree is exactly the one ``d`` describes (no value dropped, coerced or reordered)."""
    by_id = {b['id']: b for b in d['branches']}
    assert sorted(by_id) == [b.id for b in tree.branches]
    for b in tree.branches:
        src = by_id[b.id]
        assert type(src['id']) is int and b.parent == src['parent']
        np.testing.assert_array_equal(b.points, np.asarray(src['points'], float))
        np.testing.assert_array_equal(b.radius, np.broadcast_to(np.asarray(src['radius'], float), (len(b.points),)))
    assert [(t.name, t.branch) for t in tree.targets] == [(str(t['name']), t['branch']) for t in d.get('targets', [])]
    for t, src in zip(tree.targets, d.get('targets', [])):
        assert type(src['branch']) is int
        np.testing.assert_array_equal(t.point, np.asarray(src['point'], float))


@SETTINGS
@given(valid_trees())
def test_a_valid_tree_loads_exactly(d):
    _same_tree(VesselTree.from_dict(copy.deepcopy(d)), d)


@SETTINGS
@given(valid_trees(), st.data())
def test_a_defective_tree_raises_anatomy_error_or_loads_exactly(d, data):
    kind, mutate = data.draw(st.sampled_from(_mutations(d)), label='defect')
    bad = copy.deepcopy(d)
    if mutate is None:
        bad = [bad]
    else:
        mutate(bad)
    try:
        tree = VesselTree.from_dict(bad)
    except AnatomyError as exc:
        assert str(exc) and '\n' not in str(exc).strip(), f'{kind}: the error is not one line: {exc!r}'
        return
    except Exception as exc:  # noqa: BLE001 - the property: no other exception type
        pytest.fail(f'{kind}: {type(exc).__name__}: {exc} (expected AnatomyError)')
    _same_tree(tree, bad)


@SETTINGS
@given(valid_trees(), st.integers(1, 200))
def test_a_truncated_file_raises_anatomy_error(tmp_path_factory, d, cut):
    text = json.dumps(d)
    assume(cut < len(text))
    path = tmp_path_factory.mktemp('anatomy') / 'tree.json'
    path.write_text(text[:-cut])
    with pytest.raises(AnatomyError, match='not valid JSON'):
        VesselTree.load(path)


def test_a_binary_file_raises_anatomy_error(tmp_path):
    path = tmp_path / 'tree.json'
    path.write_bytes(b'\xff\xfe\x00garbage' + json.dumps(_one_tree()).encode())
    with pytest.raises(AnatomyError, match='not a UTF-8 text file') as exc:
        VesselTree.load(path)
    assert '\n' not in str(exc.value)


def test_a_missing_file_raises_anatomy_error(tmp_path):
    with pytest.raises(AnatomyError, match='no such file'):
        VesselTree.load(tmp_path / 'missing.json')


def test_a_directory_raises_anatomy_error(tmp_path):
    with pytest.raises(AnatomyError, match='is a directory') as exc:
        VesselTree.load(tmp_path)
    assert '\n' not in str(exc.value)


def _one_tree() -> dict:
    return {'format': 'guidewire-anatomy/1', 'name': 'y',
            'insertion': {'point': [0, 0, 0], 'direction': [0, 0, 1]},
            'branches': [{'id': 0, 'parent': None, 'points': [[0, 0, 0], [0, 0, 10], [0, 0, 20]], 'radius': 2.0},
                         {'id': 1, 'parent': 0, 'points': [[0, 0, 10], [5, 0, 15]], 'radius': 1.0}],
            'targets': [{'name': 'T1', 'branch': 1, 'point': [5, 0, 15]}]}


@pytest.mark.parametrize('field, value', [('branch', 'abc'), ('branch', math.nan), ('branch', math.inf),
                                          ('branch', 1.5), ('branch', True), ('branch', 1.0), ('id', True),
                                          ('id', 1.0), ('parent', False), ('parent', 0.0)])
def test_a_non_integer_id_raises_anatomy_error(field, value):
    """A target branch, branch id or parent that is not a JSON integer (bool and float, even integral, are not)
    raises a one-line AnatomyError: never int() of it, never true read as 1 or 1.5 truncated to 1."""
    d = _one_tree()
    if field == 'branch':
        d['targets'][0]['branch'] = value
    else:
        d['branches'][1][field] = value
    with pytest.raises(AnatomyError) as exc:
        VesselTree.from_dict(d)
    assert '\n' not in str(exc.value)
