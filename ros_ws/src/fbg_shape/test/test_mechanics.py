"""The 'mechanics' reconstruction (rest tip, stiffness step, moment linear between gratings) against analytic
wires read by the simulator's FBG array preset, the sensor calibrations against the simulator's presets, and
the configuration checks. Each analytic test also runs the bug it guards against (a flipped curvature sign, a
wrong core angle, swapped axes, an inverted stiffness ratio) and checks that its own tolerance then fails."""
import dataclasses
import math

import numpy as np
import pytest

from fbg_shape.core.fibre import FibreCalibration
from fbg_shape.core.mechanics import WIRES, MechanicsField, WireMechanics, rest_profile_of_polyline
from fbg_shape.core.reconstruct import ReconstructionConfig, ReferencePose, integrate_darboux, reconstruct_shape
from fbg_shape.core.sensors import CALIBRATIONS, calibration_for, reconstruction_config
from guidewire_sim.core.physics.wire import HEART_WIRE, LIVER_WIRE
from guidewire_sim.core.sensors.fbg import bragg_shift_pm, core_strain
from guidewire_sim.core.sensors.models import SENSORS, sensor_config

TOL = {
    'rest_tip_mm': 1e-6,        # an unloaded J tip between gratings: exact up to round-off
    'loaded_tip_mm': 0.2,       # tip force across the stiffness step: the grating astride it is off (0.13 mm)
    'bug_mm': 1.0,              # each injected bug moves the tip by more than this
}
TIP_ARC_MM = 80.0
WIRE = WireMechanics('custom', 4.5, 0.38, 31.5, 0.1)


def _layout(tip_arc_mm=TIP_ARC_MM):
    """The fbg-array preset's gratings that lie on the first ``tip_arc_mm`` (reference at arc length 0)."""
    lay = sensor_config('fbg-array').layout()
    d = np.asarray(lay.grating_tip_distance_mm)
    return dataclasses.replace(lay, grating_tip_distance_mm=tuple(d[d < tip_arc_mm - 2.0]))


def _exact_curvature(s, direction_deg, moment_per_mm=0.0, moment_deg=0.0, wire=WIRE):
    """(N, 2) curvature in the fibre frame: the rest tip towards ``direction_deg`` plus c(s) mu(s) with a tip
    force's moment mu = m (s_tip - s) towards ``moment_deg``."""
    s = np.asarray(s, float)
    u = np.array([math.cos(math.radians(direction_deg)), math.sin(math.radians(direction_deg))])
    v = np.array([math.cos(math.radians(moment_deg)), math.sin(math.radians(moment_deg))])
    tip = (s >= TIP_ARC_MM - wire.tip_length_mm).astype(float) * wire.tip_curvature_per_mm
    comp = np.where(s >= TIP_ARC_MM - wire.soft_length_mm, 1.0 / wire.soft_stiffness_ratio, 1.0)
    mu = moment_per_mm * np.clip(TIP_ARC_MM - s, 0.0, None)
    return tip[:, None] * u + (comp * mu)[:, None] * v


def _readings(layout, curvature):
    """Bragg shifts (G, C) of the gratings (means of the curvature over each grating's length), with a common
    mode (axial strain, temperature), and their arc lengths (G,) proximal first."""
    d = np.asarray(layout.grating_tip_distance_mm)[::-1]
    arc = TIP_ARC_MM - d
    half = 0.5 * layout.grating_length_mm
    kappa = np.array([curvature(np.linspace(a - half, a + half, 801)).mean(0) for a in arc])
    eps = core_strain(kappa, np.zeros(len(arc)), np.full(len(arc), 3e-4), d, layout)
    return bragg_shift_pm(eps, np.full(len(arc), 15.0), layout), arc


def _exact_tip(curvature):
    """The tip of the exact field, integrated on a 0.01 mm grid with its breakpoints (Magnus, 4th order)."""
    class Field:
        breakpoints = np.array([TIP_ARC_MM - WIRE.tip_length_mm, TIP_ARC_MM - WIRE.soft_length_mm])

        def __call__(self, s):
            k = curvature(s)
            return np.column_stack([-k[:, 1], k[:, 0], np.zeros(len(k))])
    grid = np.unique(np.concatenate([np.linspace(0.0, TIP_ARC_MM, 8001), Field.breakpoints]))
    pos, _ = integrate_darboux(Field(), grid, _reference())
    return pos[-1]


def _reference():
    return ReferencePose(0.0, np.zeros(3), np.eye(3))


def _tip(shift, arc, calibration, config):
    return reconstruct_shape(shift, arc, calibration, _reference(), TIP_ARC_MM, config).tip_position_mm


MECHANICS = ReconstructionConfig(method='mechanics', wire=WIRE)


@pytest.mark.numerical
@pytest.mark.parametrize('direction_deg', [0.0, 75.0, 200.0])
def test_unloaded_tip_between_gratings_keeps_its_rest_circle(direction_deg):
    """Only one 4 mm grating (0.5-4.5 mm from the end) lies on the 4.5 mm J tip: 'mechanics' puts the rest circle
    there and is exact; interpolating the curvature is millimetres off."""
    lay = _layout()
    curv = lambda s: _exact_curvature(s, direction_deg)    # noqa: E731
    shift, arc = _readings(lay, curv)
    truth = _exact_tip(curv)
    # the analytic tip: straight to the tip's start, then the circle towards direction_deg
    k0, phi = WIRE.tip_curvature_per_mm, WIRE.tip_curvature_per_mm * WIRE.tip_length_mm
    u = np.array([math.cos(math.radians(direction_deg)), math.sin(math.radians(direction_deg)), 0.0])
    analytic = np.array([0, 0, TIP_ARC_MM - WIRE.tip_length_mm]) + (1 - math.cos(phi)) / k0 * u + [0, 0, math.sin(phi)
                                                                                                       / k0]
    assert np.linalg.norm(truth - analytic) < 1e-9
    cal = FibreCalibration.from_layout(lay)
    assert np.linalg.norm(_tip(shift, arc, cal, MECHANICS) - truth) < TOL['rest_tip_mm']
    assert np.linalg.norm(_tip(shift, arc, cal, ReconstructionConfig()) - truth) > 0.2     # 0.46 mm
    # the bugs this test catches: each moves the tip beyond the tolerance
    angles = np.asarray(cal.core_angles_rad)
    # the swap mirrors the angles: (k1, k2) is read as (k2, k1)
    bugs = {'curvature sign': dataclasses.replace(cal, core_angles_rad=tuple(angles + math.pi)),
            'core angle off by one core': dataclasses.replace(cal, core_angles_rad=tuple(angles + math.pi / 3)),
            'swapped axes': dataclasses.replace(cal, core_angles_rad=tuple(math.pi / 2 - angles))}
    for name, wrong in bugs.items():
        err = np.linalg.norm(_tip(shift, arc, wrong, MECHANICS) - truth)
        assert err > TOL['bug_mm'], (name, err)


@pytest.mark.numerical
def test_tip_force_across_the_stiffness_step():
    """A tip force bends the wire with a moment linear from the free end; the soft distal 31.5 mm bends 10x more
    for the same moment. 'mechanics' follows it between 5 mm gratings; the interpolation and a wrong stiffness
    ratio do not."""
    lay = _layout()
    curv = lambda s: _exact_curvature(s, 40.0, moment_per_mm=2.5e-4, moment_deg=160.0)    # noqa: E731
    shift, arc = _readings(lay, curv)
    truth = _exact_tip(curv)
    cal = FibreCalibration.from_layout(lay)
    good = np.linalg.norm(_tip(shift, arc, cal, MECHANICS) - truth)
    plain = np.linalg.norm(_tip(shift, arc, cal, ReconstructionConfig()) - truth)
    inverted = np.linalg.norm(_tip(shift, arc, cal, ReconstructionConfig(
        method='mechanics', wire=dataclasses.replace(WIRE, soft_stiffness_ratio=10.0))) - truth)
    assert good < TOL['loaded_tip_mm'], good
    # measured (4 mm gratings): 0.13 mm, interpolation 1.45 mm
    assert min(plain, inverted) > max(5 * good, TOL['loaded_tip_mm']), (plain, inverted, good)


@pytest.mark.numerical
def test_every_reading_is_the_mean_of_the_field_over_its_grating():
    """Contacts at two grating centres kink the moment: a grating there reads the mean of a tent, below its
    peak. The knot values solve for the means, so the field is the wire itself (its means are the readings),
    where knots set to the readings lose part of each peak; a grating reaching into the introducer (behind the
    reference at 1 mm) is matched over its part beyond."""
    kinks_s = [0.0, 37.5, 62.5, TIP_ARC_MM]
    kinks_mu = np.array([[0.0, 0.0], [3e-3, 1e-3], [-2e-3, 4e-4], [0.0, 0.0]])
    u = np.array([math.cos(1.0), math.sin(1.0)])

    def curvature(s):
        s = np.asarray(s, float)
        mu = np.column_stack([np.interp(s, kinks_s, kinks_mu[:, k]) for k in range(2)])
        comp = np.where(s >= TIP_ARC_MM - WIRE.soft_length_mm, 1.0 / WIRE.soft_stiffness_ratio, 1.0)
        tip = (s >= TIP_ARC_MM - WIRE.tip_length_mm) * WIRE.tip_curvature_per_mm
        return tip[:, None] * u + comp[:, None] * mu

    def mean_over(lo, hi, f=curvature):
        x = np.linspace(lo, hi, 40001)
        return f(0.5 * (x[1:] + x[:-1])).mean(0)
    centres = np.arange(2.5, 78.0, 5.0)
    lengths = np.full(len(centres), 4.0)
    centres[0], lengths[0] = 2.5, 3.0            # the first grating's part beyond the reference: [1, 4] mm
    kappa = np.array([mean_over(c - L / 2, c + L / 2) for c, L in zip(centres, lengths)])
    field = MechanicsField(centres, kappa, lengths, TIP_ARC_MM, WIRE, start_mm=1.0)
    assert np.allclose(field.tip_direction, u, atol=1e-9)
    span = np.linspace(1.0, TIP_ARC_MM, 3001)
    assert np.abs(field.curvature(span) - curvature(span)).max() < 1e-6
    assert np.abs(field.window_means(centres[1:]) - kappa[1:]).max() < 1e-6
    assert np.abs(mean_over(1.0, 4.0, field.curvature) - kappa[0]).max() < 1e-6
    # the bug this guards against: knots set to the readings sit below the peaks
    for c in (37.5, 62.5):
        g = int(np.argmin(np.abs(centres - c)))
        reading = kappa[g] / (1.0 / WIRE.soft_stiffness_ratio if c > TIP_ARC_MM - WIRE.soft_length_mm else 1.0)
        peak = kinks_mu[kinks_s.index(c)]
        assert np.linalg.norm(reading - peak) > 0.03 * np.linalg.norm(peak), (c, reading, peak)   # 4.5, 7.7 %


@pytest.mark.unit
def test_dense_gauges_are_interpolated_between_and_modelled_at_the_ends():
    s = np.arange(10.0, 79.0, 0.65)
    kappa = np.column_stack([0.05 * np.sin(s / 3.0), 0.02 * np.cos(s / 5.0)])
    field = MechanicsField(s, kappa, 0.65, TIP_ARC_MM, WIRE, start_mm=0.0, min_gap_mm=2.0)
    inner = np.linspace(s[0], s[-1], 500)
    expect = np.column_stack([np.interp(inner, s, kappa[:, k]) for k in range(2)])
    assert np.allclose(field.curvature(inner), expect, atol=1e-12)
    # beyond the last gauge: the rest tip and a moment falling to 0 at the free end
    end = field.curvature([TIP_ARC_MM])[0]
    assert np.allclose(end, WIRE.tip_curvature_per_mm * field.tip_direction, atol=1e-12)


@pytest.mark.unit
@pytest.mark.parametrize('name', SENSORS)
def test_sensor_calibrations_match_the_simulator_presets(name):
    sim = FibreCalibration.from_layout(sensor_config(name).layout())
    ours = calibration_for(name)
    assert np.allclose(ours.core_angles_rad, sim.core_angles_rad, atol=1e-12)
    for k in ('core_offset_mm', 'centre_core', 'spin_rad_per_mm', 'strain_to_pm', 'grating_length_mm'):
        assert getattr(ours, k) == pytest.approx(getattr(sim, k), rel=1e-12), k
    assert set(CALIBRATIONS) == set(SENSORS)


@pytest.mark.unit
@pytest.mark.parametrize('name, wire', [('heart', HEART_WIRE), ('liver', LIVER_WIRE)])
def test_wire_presets_are_the_simulators_wires(name, wire):
    ours, preset = WireMechanics.from_wire(wire), WIRES[name]
    scalars = ('tip_length_mm', 'tip_curvature_per_mm', 'soft_length_mm', 'soft_stiffness_ratio')
    assert dataclasses.replace(ours, name=name, rest_bounds_from_tip_mm=(), rest_curvature_per_mm=()) == \
        dataclasses.replace(preset, rest_bounds_from_tip_mm=(), rest_curvature_per_mm=()), scalars
    assert np.allclose(ours.rest_bounds_from_tip_mm, preset.rest_bounds_from_tip_mm, atol=1e-9)
    assert np.allclose(ours.rest_curvature_per_mm, preset.rest_curvature_per_mm, atol=1e-4)


@pytest.mark.unit
def test_rest_profile_of_a_polyline_is_its_chord_turns():
    """Nodes every h on a straight line then on a circle of curvature k: the chords turn by k h at every node
    inside the arc, by k h / 2 at the node where it starts, and by nothing on the straight part; the tip's last
    half edge carries no turn."""
    h, k, straight, arc = 0.5, 0.3, 10, 8
    s = h * np.arange(straight + arc + 1)
    phi = k * np.clip(s - s[straight], 0.0, None)
    pts = np.column_stack([np.where(phi > 0, (1 - np.cos(phi)) / k, 0.0), np.zeros_like(s),
                           np.where(phi > 0, s[straight] + np.sin(phi) / k, s)])
    bounds, curvature = rest_profile_of_polyline(s, pts)
    assert np.allclose(bounds, 0.5 * h + h * np.arange(arc + 1), atol=1e-12)
    assert np.allclose(curvature[:-1], k, atol=1e-9) and curvature[-1] == pytest.approx(0.5 * k, abs=1e-9)
    # a field with that profile: its rest turn up to the tip is the polyline's total turn
    wire = WireMechanics('custom', 0.0, 0.0, 0.0, 1.0, tuple(bounds), tuple(curvature))
    field = MechanicsField(np.array([s[-1] - 20.0]), np.zeros((1, 2)), 0.0, s[-1], wire)
    x = np.linspace(s[-1] - 10.0, s[-1], 200001)
    turn = np.trapezoid(np.linalg.norm(field.curvature(x), axis=1), x)
    assert turn == pytest.approx(k * h * (arc - 0.5), rel=1e-4)


@pytest.mark.unit
def test_configuration_errors():
    with pytest.raises(ValueError, match='needs wire'):
        ReconstructionConfig(method='mechanics')
    with pytest.raises(ValueError, match='method'):
        ReconstructionConfig(method='spline')
    with pytest.raises(ValueError, match='torsion-free'):
        ReconstructionConfig(method='mechanics', wire=WIRE, twist=True)
    with pytest.raises(ValueError):
        WireMechanics(soft_stiffness_ratio=0.0)
    with pytest.raises(ValueError, match='unknown sensor'):
        calibration_for('luna')
    with pytest.raises(ValueError, match='unknown wire'):
        reconstruction_config('mechanics', 'brain')
    assert reconstruction_config('mechanics', 'liver').wire == WIRES['liver']
    assert reconstruction_config('interpolation').method == 'interpolation'


@pytest.mark.unit
def test_reference_inside_the_introducer_with_its_exit():
    """A reference 6 mm deep in the introducer and ``straight_until_mm`` at its exit: the same wire beyond the
    exit as from a reference at the exit, straight before it; the exit must lie before the tip."""
    lay = _layout()
    curv = lambda s: _exact_curvature(s, 75.0, moment_per_mm=2.5e-4, moment_deg=10.0)    # noqa: E731
    shift, arc = _readings(lay, curv)
    cal = FibreCalibration.from_layout(lay)
    at_exit = reconstruct_shape(shift, arc, cal, _reference(), TIP_ARC_MM, MECHANICS)
    deep = ReferencePose(-6.0, np.array([0.0, 0.0, -6.0]), np.eye(3))
    est = reconstruct_shape(shift, arc, cal, deep, TIP_ARC_MM, MECHANICS, straight_until_mm=0.0)
    assert np.linalg.norm(est.tip_position_mm - at_exit.tip_position_mm) < 1e-9
    p = est.position_at([-6.0, -3.0, 0.0])
    assert np.allclose(p, [[0, 0, -6.0], [0, 0, -3.0], [0, 0, 0]], atol=1e-12)
    assert np.allclose(est.position_at([40.0]), at_exit.position_at([40.0]), atol=1e-9)
    with pytest.raises(ValueError, match='straight_until_mm'):
        reconstruct_shape(shift, arc, cal, deep, TIP_ARC_MM, MECHANICS, straight_until_mm=TIP_ARC_MM + 1.0)
