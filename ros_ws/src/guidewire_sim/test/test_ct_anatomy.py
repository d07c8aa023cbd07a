"""The real-CT test anatomies (liver, heart) and the ``gwnav anatomy`` CLI."""
from __future__ import annotations

import json
import time

import numpy as np
import pytest

from guidewire_sim import anatomy_cli
from guidewire_sim.core.anatomy.ct_trees import build_anatomy, build_heart, build_liver, fallback_ybif
from guidewire_sim.core.anatomy.growth import (
    GrowthParams,
    approach_turns,
    bifurcation_angles,
    end_tangent,
    grow_centerline,
    max_turning_deg,
    smooth_polyline,
    tail,
    tube_clearance,
    turning_deg,
)
from guidewire_sim.core.anatomy.heart import (
    HeartConfig,
    heart_fields,
    heart_surface_normal,
    surface_offset_error,
    validate_heart,
)
from guidewire_sim.core.anatomy.liver import LiverConfig, liver_fields, liver_margin_ok, validate_liver
from guidewire_sim.core.anatomy.tree import AnatomyError, VesselTree


@pytest.fixture(scope='module')
def liver() -> VesselTree:
    return build_liver(0)


@pytest.fixture(scope='module')
def heart() -> VesselTree:
    return build_heart(0)


def _entry_diameter(tree: VesselTree) -> float:
    c = tree.closest(tree.insertion.point, branches=[0])
    return 2.0 * c.radius_mm


@pytest.mark.unit
@pytest.mark.parametrize('which, n_targets, diameter', [('liver', 5, 7.0), ('heart', 4, 3.8)])
def test_targets_depths_and_entry(which, n_targets, diameter, request):
    tree = request.getfixturevalue(which)
    assert [t.name for t in tree.targets] == [f'T{i + 1}' for i in range(n_targets)]
    depths = [tree.bifurcations_to(t.name) for t in tree.targets]
    assert all(2 <= d <= 4 for d in depths)
    assert len(set(depths)) >= 2                          # a spread of depths
    assert abs(_entry_diameter(tree) - diameter) < 0.1
    leaves = {b.id for b in tree.branches} - {b.parent for b in tree.branches}
    assert all(t.branch in leaves for t in tree.targets)
    assert 0 < tree.random_baseline() < 0.5


@pytest.mark.unit
@pytest.mark.parametrize('which, r_min, seg_min', [('liver', 2.5, 15.0), ('heart', 1.5, 12.0)])
def test_tapering_lengths_angles(which, r_min, seg_min, request):
    tree = request.getfixturevalue(which)
    for b in tree.branches:
        assert b.radius.min() >= r_min - 1e-9
        assert b.length >= seg_min
        assert np.all(np.diff(b.radius) <= 1e-9)          # no widening along a branch
        if b.parent is not None:
            assert b.radius[0] <= tree.branch(b.parent).radius[-1] + 1e-9
            assert len(tree.children(b.parent)) == 2      # binary bifurcations
        spacing = np.linalg.norm(np.diff(b.points, axis=0), axis=1)
        assert spacing.max() < 1.5
    for _, _, angle in bifurcation_angles(tree):
        assert 25.0 <= angle <= 70.0
    assert min(b.radius.min() for b in tree.branches) < tree.branch(0).radius[0]


@pytest.mark.numerical
def test_liver_inside_mask_and_clear(liver):
    fields, cfg = liver_fields(), LiverConfig()
    assert fields.ivc(liver.insertion.point) == 0.0      # insertion point in the IVC
    for b in liver.branches[1:]:
        assert liver_margin_ok(fields, b.points, b.radius, cfg).all()
    # most of the tree is genuinely inside the liver, not in the IVC exemption
    pts = np.concatenate([b.points for b in liver.branches[1:]])
    assert np.mean(fields.liver(pts) > 0) > 0.9
    gap, _ = tube_clearance(liver, cfg.junction_zone_mm)
    assert gap > 0.5
    assert validate_liver(liver) == []


@pytest.mark.numerical
def test_heart_on_surface_and_clear(heart):
    fields, cfg = heart_fields(), HeartConfig()
    for b in heart.branches:
        assert surface_offset_error(fields, b.points, b.radius).max() <= cfg.surface_tolerance_mm
    gap, _ = tube_clearance(heart, cfg.junction_zone_mm)
    assert gap > 0.5
    assert validate_heart(heart) == []


@pytest.mark.unit
def test_determinism_and_round_trip(liver, heart, tmp_path):
    assert build_heart(0).to_dict() == heart.to_dict()
    assert build_heart(1).to_dict() != heart.to_dict()
    for tree in (liver, heart):
        back = VesselTree.load(tree.save(tmp_path / f'{tree.name}.json'))
        assert back.to_dict() == tree.to_dict()
        assert [back.bifurcations_to(t.name) for t in back.targets] == \
               [tree.bifurcations_to(t.name) for t in tree.targets]
        mesh = tree.to_mesh()
        assert len(mesh.faces) > 1000


@pytest.mark.unit
def test_liver_other_seed_differs(liver):
    other = build_liver(1)
    assert other.to_dict() != liver.to_dict()
    assert validate_liver(other) == []


@pytest.mark.unit
def test_heart_other_seed_valid(heart):
    other = build_heart(1)
    assert validate_heart(other) == []
    assert [t.name for t in other.targets] == ['T1', 'T2', 'T3', 'T4']


@pytest.mark.slow
@pytest.mark.parametrize('which', ['heart', 'liver'])
def test_every_seed_builds(which):
    build, validate = (build_heart, validate_heart) if which == 'heart' else (build_liver, validate_liver)
    build(0)                                              # fields cached, not timed
    for seed in range(10):
        # CPU time, not wall time: a second job on the machine must not fail the bound (a build under four
        # processes on two cores took 40 s of wall time); it still catches a growth search that runs away.
        # Heart seed 6 took 25.9 s of CPU time on an idle AMD EPYC (2026-12-17) and 30.7 s in a CI run there
        t0 = time.process_time()
        tree = build(seed)
        assert time.process_time() - t0 < 60.0, seed
        assert validate(tree) == [], seed
        assert all(2 <= tree.bifurcations_to(t.name) <= 4 for t in tree.targets)


@pytest.mark.unit
def test_build_anatomy_names():
    with pytest.raises(AnatomyError, match='unknown anatomy'):
        build_anatomy('kidney')
    y = build_anatomy('ybif')
    assert {t.name for t in y.targets} >= {'T1', 'T2'}
    assert fallback_ybif().random_baseline() == 0.5


@pytest.mark.unit
def test_cli_build_and_show(tmp_path, capsys):
    assert anatomy_cli.main(['anatomy', 'build', 'heart', '--out', str(tmp_path), '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['name'] == 'heart' and len(out['targets']) == 4
    assert {'json', 'mesh', 'branches', 'targets', 'random_baseline', 'seconds'} <= out.keys()
    assert (tmp_path / 'heart.json').is_file() and (tmp_path / 'heart.stl').stat().st_size > 0
    assert anatomy_cli.main(['anatomy', 'show', str(tmp_path / 'heart.json'), '--json']) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown['organ'] == 'heart' and (tmp_path / 'heart.png').stat().st_size > 10_000
    assert anatomy_cli.main(['anatomy', 'build', 'ybif', '--out', str(tmp_path)]) == 0
    assert 'ybif' in capsys.readouterr().out
    png = tmp_path / 'y.png'
    assert anatomy_cli.main(['anatomy', 'show', str(tmp_path / 'ybif.json'), '--out', str(png)]) == 0
    assert png.is_file()


@pytest.mark.unit
@pytest.mark.parametrize('argv', [['anatomy', 'build', 'kidney'],
                                  ['anatomy', 'show', 'MISSING'],
                                  ['anatomy', 'show', 'BAD'],
                                  ['anatomy', 'show', 'NOTTREE'],
                                  ['anatomy', 'show', 'x.json', '--organ', 'lung'],
                                  ['anatomy', 'frobnicate']])
def test_cli_bad_input(argv, tmp_path, capsys):
    (tmp_path / 'BAD').write_text('{not json')
    (tmp_path / 'NOTTREE').write_text('{"format": "guidewire-anatomy/1", "name": "x"}')
    argv = [str(tmp_path / a) if a in ('MISSING', 'BAD', 'NOTTREE') else a for a in argv]
    with pytest.raises(SystemExit) as exc:
        anatomy_cli.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('gwnav: error: ')


@pytest.mark.unit
def test_cli_help_on_every_level(capsys):
    for argv in (['--help'], ['anatomy', '--help'], ['anatomy', 'build', '--help'], ['anatomy', 'show', '--help']):
        with pytest.raises(SystemExit) as exc:
            anatomy_cli.main(argv)
        assert exc.value.code == 0
        assert 'usage' in capsys.readouterr().out


# ------------------------------------------------------------------------------------- straight approaches
def _arc(radius_mm: float, angle_rad: float, n: int) -> np.ndarray:
    a = np.linspace(0.0, angle_rad, n)
    return np.stack([radius_mm * np.cos(a), radius_mm * np.sin(a), np.zeros(n)], axis=1)


@pytest.mark.numerical
def test_turning_measures_against_analytic_curves():
    line = np.stack([np.linspace(0, 9, 10), np.zeros(10), np.zeros(10)], 1)
    assert turning_deg(line) == pytest.approx(0.0, abs=1e-9)
    # a polygon of n chords inscribed in a circular arc of central angle A turns by A (n - 1) / n
    assert turning_deg(_arc(20.0, np.radians(40.0), 15)) == pytest.approx(40.0 * 13 / 14, rel=1e-9)
    last_15_deg = tail(_arc(20.0, np.radians(60.0), 601), 20.0 * np.radians(15.0))
    assert turning_deg(last_15_deg) == pytest.approx(15.0, abs=0.1)
    # an S-bend counts both arcs (its net change of direction is 0)
    first = _arc(10.0, np.radians(30.0), 30)
    s_bend = np.vstack([first, (2 * first[-1] - first[::-1])[1:]])     # point-mirrored about its end
    assert turning_deg(s_bend) == pytest.approx(2 * 30.0 * 28 / 29, rel=1e-9)
    # on a sphere of radius R a great circle does not turn within the surface and a circle of latitude
    # phi turns by 2 pi sin(phi) (Gauss-Bonnet), while both turn by 2 pi in 3D
    R, phi = 30.0, np.radians(35.0)
    normal = lambda p: p / np.linalg.norm(p)                                    # noqa: E731
    great = _arc(R, 2 * np.pi, 721)
    lat = _arc(R * np.cos(phi), 2 * np.pi, 721) + np.array([0.0, 0.0, R * np.sin(phi)])
    assert turning_deg(great, normal) == pytest.approx(0.0, abs=1e-6)
    assert turning_deg(lat, normal) == pytest.approx(360.0 * np.sin(phi) * 719 / 720, rel=1e-3)
    assert turning_deg(lat) == pytest.approx(360.0 * 719 / 720, rel=1e-6)
    # a 60 degree corner is a kink over any window that holds it; a gentle arc is not
    k = np.arange(1, 10.0)
    corner = np.vstack([line, np.stack([9.0 + 0.5 * k, np.sqrt(0.75) * k, np.zeros(9)], 1)])
    assert max_turning_deg(corner, 4.0) == pytest.approx(60.0, abs=1e-6)
    assert max_turning_deg(_arc(40.0, 1.0, 41), 4.0) == pytest.approx(np.degrees(4.0 / 40.0), rel=0.05)


@pytest.mark.unit
def test_smoothing_keeps_ends_and_growth_ends_straight():
    rng = np.random.default_rng(3)
    pts = np.cumsum(rng.normal(size=(30, 3)), axis=0)
    np.testing.assert_allclose(smooth_polyline(pts, 2.0)[[0, -1]], pts[[0, -1]])
    line = np.outer(np.linspace(0, 1, 12), [3.0, -1.0, 2.0])
    np.testing.assert_allclose(smooth_polyline(line, 2.0), line, atol=1e-12)
    # a goal far to the side bends the branch, except over its last straight_end_mm
    kw = dict(start=np.zeros(3), direction=np.array([0.0, 0.0, 1.0]), length_mm=40.0,
              goal=np.array([200.0, 0.0, 0.0]), radius_mm=(3.0, 3.0),
              params=GrowthParams(max_curvature_per_mm=0.03, goal_gain=0.6))
    bent = grow_centerline(**kw)
    straight = grow_centerline(**kw, straight_end_mm=18.0)
    assert turning_deg(tail(bent, 12.0)) > 15.0
    assert turning_deg(tail(straight, 12.0)) < 1.0
    assert turning_deg(straight) > 20.0                    # it still turned towards the goal before
    with pytest.raises(ValueError, match='straight_end_mm'):
        grow_centerline(**kw, straight_end_mm=-1.0)
    with pytest.raises(ValueError, match='step_mm'):
        GrowthParams(step_mm=0.0)


@pytest.mark.numerical
@pytest.mark.parametrize('which, seed', [('liver', 0), ('liver', 1), ('heart', 0), ('heart', 1)])
def test_bifurcations_are_approached_straight(which, seed, request):
    """A wire's stiff shaft hugs the outer wall of a bend: every parent must reach its bifurcation straight.

    Over the last ``approach_window_diameters`` diameters before each bifurcation (and the whole root
    from the insertion point) the total turning stays within ``max_approach_turn_deg`` (liver: in 3D;
    heart: within the epicardial surface, whose own bend is the same for both daughters). The liver
    root is a straight line along the insertion direction. (The trees grown with steering up to the
    junction turned by 20-90 degrees there.)
    """
    build = build_liver if which == 'liver' else build_heart
    tree = request.getfixturevalue(which) if seed == 0 else build(seed)
    cfg = LiverConfig() if which == 'liver' else HeartConfig()
    normal = None if which == 'liver' else heart_surface_normal(heart_fields(cfg.surface_smoothing_mm))
    turns = approach_turns(tree, cfg.approach_window_diameters, normal)
    assert {p for p, _, _ in turns} == {b.parent for b in tree.branches if b.parent is not None}
    for pid, window, turn in turns:
        if pid != 0:
            assert window == pytest.approx(2.0 * cfg.approach_window_diameters * tree.branch(pid).radius[-1])
        assert turn <= cfg.max_approach_turn_deg, (pid, window, turn)
    assert next(w for p, w, _ in turns if p == 0) > 10.0    # the root: all of it from the insertion point
    if which == 'liver':
        root = tree.branch(0)
        assert turning_deg(root.points) < 1e-6
        assert float(end_tangent(root.points) @ tree.insertion.direction) > np.cos(np.radians(0.5))
        assert validate_liver(tree) == []
    else:
        assert max(max_turning_deg(b.points, cfg.kink_window_mm) for b in tree.branches) <= cfg.max_kink_deg
        assert validate_heart(tree) == []
