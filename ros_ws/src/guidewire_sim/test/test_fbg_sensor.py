"""The simulated FBG fibre (core/fbg_sensor.py): strain model against the exact geometry of a core, the
continuous fibre curve against the simulator's own frames and strains, Bragg shift, noise and temperature."""
import dataclasses
import math

import numpy as np
import pytest
from scipy.linalg import expm

from guidewire_sim.core.anatomy.procedural import ybif_tree
from guidewire_sim.core.harness.oracle import OracleController
from guidewire_sim.core.physics.simulator import Simulator
from guidewire_sim.core.physics.wire import HEART_WIRE, LIVER_WIRE
from guidewire_sim.core.sensors.fbg import (
    FbgSensor,
    FibreLayout,
    SensorConfig,
    bragg_shift_pm,
    core_strain,
    fibre_shape,
)

TOL = {
    'core_length_strain': 1.5e-5,   # linear strain model vs exact core length (second-order terms ~8e-6 here)
    'frames': 1e-9,                 # fibre curve reaches every edge frame
    'twist_free': 1e-9,             # rad/mm: a free fibre has no twist
    'sim_curvature_rel': 0.02,      # fibre-frame curvature vs the simulator's DER curvature (twist couples ~1 %)
    'noise_std_rel': 0.03,          # sample std of 40,000 readings vs the configured noise
    'drift_std_rel': 0.15,          # OU stationary std from 4,000 correlated samples
}


def _hat(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


@pytest.fixture(scope='module')
def bent_state():
    """A wire pushed and turned into the Y bifurcation by the oracle (bent shaft, J tip, some twist)."""
    sim = Simulator(ybif_tree(35.0, 4.0), HEART_WIRE)
    sim.reset(initial_rotation_rad=0.8)
    oracle = OracleController('T1')
    for _ in range(150):
        res = sim.step(*oracle.command(sim, sim.tree))
    assert res.converged
    return res.state


@pytest.fixture(scope='module')
def twisted_state():
    """A DER state of the heart wire laid on a helix (radius 10 mm, pitch 2 pi 6 mm) with its material frame
    twisted at 0.02 rad/mm relative to parallel transport, from node 40 on (a stand-in for the free part)."""
    from types import SimpleNamespace

    from guidewire_sim.core.physics.rod import Rod
    rod = Rod(HEART_WIRE)
    s = rod.disc.s
    a, b = 10.0, 6.0
    c = math.hypot(a, b)
    u = np.maximum(s - s[40], 0.0) / c
    straight = s < s[40]
    x = np.column_stack([a * np.cos(u), a * np.sin(u), b * u])
    x[straight] = x[40] + (s[straight] - s[40])[:, None] * np.array([0.0, a, b]) / c
    s_mid = 0.5 * (s[:-1] + s[1:])
    theta = 0.3 + 0.02 * np.maximum(s_mid - s[40], 0.0)
    rod.set_configuration(x, theta, np.array([1.0, 0.0, 0.0]))
    kappa, twist = rod.strains()
    return SimpleNamespace(arc_length_mm=s.copy(), positions_mm=rod.x.copy(), frames=rod.frames(),
                           curvature_per_mm=kappa, twist_per_mm=twist, first_free_node=41, insertion_mm=s[-1] - s[41],
                           time_s=0.0)


# --------------------------------------------------------------------------- layout and Bragg model
@pytest.mark.unit
@pytest.mark.parametrize('kwargs', [
    {'grating_tip_distance_mm': (1.0, 1.0, 2.0)},
    {'grating_tip_distance_mm': (2.0, 1.0)},
    {'grating_tip_distance_mm': (-1.0, 1.0)},
    {'grating_tip_distance_mm': (1.0,)},
    {'grating_tip_distance_mm': (1.0, float('nan'))},
    {'grating_tip_distance_mm': (1.0, 2.0), 'core_angles_deg': (0.0, 120.0)},
    {'grating_tip_distance_mm': (1.0, 2.0), 'core_angles_deg': (0.0, 180.0, 360.0)},
    {'grating_tip_distance_mm': (1.0, 2.0), 'core_offset_um': 0.0},
    {'grating_tip_distance_mm': (1.0, 2.0), 'photoelastic_coefficient': 1.2},
    {'grating_tip_distance_mm': (1.0, 2.0), 'spin_rad_per_mm': -0.1},
])
def test_malformed_layout_is_rejected(kwargs):
    with pytest.raises(ValueError):
        FibreLayout(**kwargs)


@pytest.mark.unit
def test_graded_layout_is_dense_distally_and_sparse_proximally():
    lay = FibreLayout.graded(distal_spacing_mm=1.0, proximal_spacing_mm=10.0, distal_length_mm=30.0,
                             sensed_length_mm=100.0, first_mm=1.0)
    d = np.asarray(lay.grating_tip_distance_mm)
    assert d[0] == 1.0 and np.allclose(np.diff(d[d <= 30.0]), 1.0)
    assert np.allclose(np.diff(d[d >= 30.0]), 10.0) and d[-1] == 100.0
    assert lay.n_cores == 4 and lay.n_outer == 3
    with pytest.raises(ValueError):
        FibreLayout.graded(distal_spacing_mm=0.0)


@pytest.mark.unit
def test_bragg_shift_matches_hand_computed_sensitivities():
    lay = FibreLayout((1.0, 2.0))
    # 1 microstrain: 1550 nm (1 - 0.22) = 1.209 pm; 1 K: 1550 nm (0.55e-6 + 6.7e-6) = 11.2375 pm
    shift = bragg_shift_pm(np.array([[1e-6, 0.0, 0.0, 0.0]]), np.array([0.0]), lay)
    assert shift[0, 0] == pytest.approx(1.209, rel=1e-12) and np.all(shift[0, 1:] == 0)
    thermal = bragg_shift_pm(np.zeros((1, 4)), np.array([1.0]), lay)
    assert np.allclose(thermal, 11.2375, rtol=1e-12)


@pytest.mark.unit
def test_core_on_the_inside_of_a_bend_is_compressed():
    lay = FibreLayout((1.0, 2.0), core_angles_deg=(0.0, 90.0, 180.0, 270.0))
    kappa = 0.2                                   # bends towards f1: the centre of curvature is on the +f1 side
    eps = core_strain(np.array([[kappa, 0.0]]), np.zeros(1), np.zeros(1), np.zeros(1), lay)[0]
    r = lay.core_offset_mm
    assert eps[0] == pytest.approx(-r * kappa) and eps[2] == pytest.approx(r * kappa)
    assert abs(eps[1]) < 1e-15 and abs(eps[3]) < 1e-15 and eps[4] == 0.0   # neutral cores and the centre core


@pytest.mark.numerical
@pytest.mark.parametrize('omega3', [0.0, 0.1, -0.1])
def test_core_strain_matches_the_exact_length_of_a_helical_core(omega3):
    """Independent check of the strain model: build the actual core line of a bent and twisted fibre with a spun
    core, measure its length and compare with the unbent, untwisted fibre's core (a plain helix)."""
    spin, r = 0.5, 35e-3
    lay = FibreLayout((1.0, 2.0), core_offset_um=35.0, spin_rad_per_mm=spin)
    kappa = np.array([0.25, -0.12])
    omega = np.array([-kappa[1], kappa[0], omega3])        # body Darboux vector, constant: a helix
    # closed-form frames and centreline of a constant body rate (Rodrigues), 0.1 mm of fibre, dense
    length, n = 0.1, 4001
    s = np.linspace(0.0, length, n)
    w = np.linalg.norm(omega)
    k = _hat(omega)
    th = w * s
    fr = (np.eye(3)[None] + (np.sin(th) / w)[:, None, None] * k
          + ((1 - np.cos(th)) / w ** 2)[:, None, None] * (k @ k))
    e3 = np.array([0.0, 0.0, 1.0])
    x = (s[:, None] * e3 + ((1 - np.cos(th)) / w ** 2)[:, None] * (k @ e3)
         + ((th - np.sin(th)) / w ** 3)[:, None] * (k @ k @ e3))
    assert np.allclose(np.diff(x, axis=0) / np.diff(s)[:, None], 0.5 * (fr[1:, :, 2] + fr[:-1, :, 2]), atol=1e-6)
    d0 = 7.0                                              # tip distance of s = 0
    for k0 in lay.core_angles_deg:
        theta = math.radians(k0) - spin * (d0 - s)     # tip distance decreases along s
        core = x + r * (np.cos(theta)[:, None] * fr[:, :, 0] + np.sin(theta)[:, None] * fr[:, :, 1])
        bent = np.linalg.norm(np.diff(core, axis=0), axis=1).sum()
        rest = length * math.sqrt(1.0 + (r * spin) ** 2)     # the same core in a straight, untwisted fibre
        exact = bent / rest - 1.0
        model = core_strain(kappa[None], np.array([omega3]), np.zeros(1), np.array([d0 - 0.5 * length]), lay)
        j = lay.core_angles_deg.index(k0)
        # the model takes the core angle at the window's middle (the core turns 0.05 rad over the window)
        assert abs(model[0, j] - exact) < TOL['core_length_strain'], (k0, model[0, j], exact)
        assert abs(exact) > 1e-3                               # a real bending strain was measured


# --------------------------------------------------------------------------- the fibre in the simulated wire
@pytest.mark.numerical
@pytest.mark.parametrize('coupling', [0.0, 0.5, 1.0])
@pytest.mark.parametrize('which', ['bent_state', 'twisted_state'])
def test_fibre_curve_reaches_every_edge_frame(which, coupling, request):
    """exp of the cell's body rate over the cell turns each edge frame into the next (scipy's expm)."""
    bent_state = request.getfixturevalue(which)
    vor = HEART_WIRE.discretize().vor
    shp = fibre_shape(bent_state, coupling, vor)
    ref = shp.reference_edge
    cells = np.diff(shp.cell_bounds_mm)
    for i in range(ref + 1, len(shp.frames)):
        step = expm(_hat(shp.darboux_per_mm[i] * cells[i]))
        assert np.abs(shp.frames[i - 1] @ step - shp.frames[i]).max() < TOL['frames']
    assert np.all(shp.darboux_per_mm[:ref + 1] == 0) and np.all(shp.darboux_per_mm[-1] == 0)
    # the free edges' tangents are the simulator's
    assert np.allclose(shp.frames[ref:, :, 2], bent_state.frames[ref:, :, 2], atol=1e-12)
    if coupling == 1.0:     # bonded: the fibre frame is the material frame
        assert np.allclose(shp.frames[ref:], bent_state.frames[ref:], atol=1e-12)


@pytest.mark.numerical
@pytest.mark.parametrize('which', ['bent_state', 'twisted_state'])
def test_bonded_fibre_curvature_is_the_simulators_and_free_fibre_has_no_twist(which, request):
    bent_state = request.getfixturevalue(which)
    vor = HEART_WIRE.discretize().vor
    bonded = fibre_shape(bent_state, 1.0, vor)
    free = fibre_shape(bent_state, 0.0, vor)
    c = bent_state.first_free_node
    n = len(vor) - 1
    cells = np.diff(bonded.cell_bounds_mm)[c:n]
    # DER's curvature (k1, k2) integrated over the Voronoi length is 2 tan(phi/2) times the bend direction;
    # the fibre curve turns by phi over the cell
    kb = np.asarray(bent_state.curvature_per_mm)[c:n] * vor[c:n, None]
    mag = np.linalg.norm(kb, axis=1, keepdims=True)
    phi = 2.0 * np.arctan(0.5 * mag)
    expected = np.where(mag > 0, kb * phi / np.maximum(mag, 1e-300), 0.0) / cells[:, None]
    got = np.column_stack([bonded.darboux_per_mm[c:n, 1], -bonded.darboux_per_mm[c:n, 0]])
    scale = np.abs(expected).max()
    assert scale > 0.05                                  # a bent wire (J tip, helix of curvature 0.074 / mm)
    assert np.abs(got - expected).max() < TOL['sim_curvature_rel'] * scale
    # the bonded fibre twists with the wire, the free one not at all; both bend alike
    twist = np.asarray(bent_state.twist_per_mm)[c:n] * vor[c:n] / cells
    if which == 'twisted_state':
        assert np.allclose(twist, 0.02, atol=1e-9)
        assert np.abs(bonded.darboux_per_mm[c:n, 2] - twist).max() < TOL['sim_curvature_rel'] * 0.02
    assert np.abs(free.darboux_per_mm[:, 2]).max() < TOL['twist_free']
    assert np.allclose(np.linalg.norm(free.darboux_per_mm[:, :2], axis=1),
                       np.linalg.norm(bonded.darboux_per_mm[:, :2], axis=1), rtol=1e-3, atol=1e-6)


@pytest.mark.unit
def test_sample_layout_reference_and_payload(bent_state):
    lay = FibreLayout.graded(1.0, 10.0, 30.0, 200.0, first_mm=1.0)
    sensor = FbgSensor(lay, HEART_WIRE, SensorConfig(noise_pm=0.0))
    smp = sensor.measure(bent_state)
    g = lay.n_gratings
    assert smp.wavelength_shift_pm.shape == (g, 4) and smp.strain.shape == (g, 4)
    assert np.all(np.diff(smp.arc_length_mm) > 0)
    assert np.allclose(smp.tip_distance_mm, smp.tip_arc_length_mm - smp.arc_length_mm)
    assert smp.stamped_array().shape == (g, 5) and smp.stamped_array().dtype == np.float32
    c = bent_state.first_free_node
    x = np.asarray(bent_state.positions_mm)
    assert np.allclose(smp.reference_position_mm, 0.5 * (x[c - 1] + x[c]))
    assert np.allclose(smp.reference_frame[:, 2], bent_state.frames[c - 1][:, 2])
    # the strains of the J tip: |eps| ~ r kappa (1.3 % at 35 um and 0.38 / mm)
    assert np.abs(smp.strain).max() == pytest.approx(lay.core_offset_mm * 0.38, rel=0.1)


@pytest.mark.unit
def test_common_mode_is_common_and_body_temperature_inside(bent_state):
    lay = FibreLayout.graded(1.0, 10.0, 30.0, 200.0)
    cfg = SensorConfig(noise_pm=0.0, drift_std_k=0.0, body_temperature_delta_k=15.0)
    smp = FbgSensor(lay, HEART_WIRE, cfg).measure(bent_state)
    thermal = smp.wavelength_shift_pm - lay.strain_to_pm * smp.strain
    assert np.allclose(thermal, thermal[:, :1], atol=1e-9)                    # the same in every core
    assert np.allclose(thermal[:, 0], lay.kelvin_to_pm * smp.temperature_delta_k)
    inside = smp.tip_distance_mm < bent_state.insertion_mm - 20
    outside = smp.tip_distance_mm > bent_state.insertion_mm + 20
    assert np.allclose(smp.temperature_delta_k[inside], 15.0, atol=0.01)
    assert np.allclose(smp.temperature_delta_k[outside], 0.0, atol=0.01)
    # the centre core reads the axial strain alone, the outer cores add bending about it
    assert np.abs(smp.strain[:, 3]).max() < 1e-3


@pytest.mark.numerical
def test_interrogator_noise_is_seeded_white_and_sized(bent_state):
    lay = FibreLayout.graded(0.5, 0.5, 30.0, 250.0)
    quiet = FbgSensor(lay, HEART_WIRE, SensorConfig(noise_pm=0.0, drift_std_k=0.0)).measure(bent_state)
    noisy = FbgSensor(lay, HEART_WIRE, SensorConfig(noise_pm=2.0, drift_std_k=0.0, seed=3))
    resid = np.concatenate([(noisy.measure(bent_state).wavelength_shift_pm - quiet.wavelength_shift_pm).ravel()
                            for _ in range(20)])
    assert len(resid) > 39_000
    assert abs(resid.std() / 2.0 - 1.0) < TOL['noise_std_rel'] and abs(resid.mean()) < 0.05
    again = FbgSensor(lay, HEART_WIRE, SensorConfig(noise_pm=2.0, seed=3)).measure(bent_state)
    same = FbgSensor(lay, HEART_WIRE, SensorConfig(noise_pm=2.0, seed=3)).measure(bent_state)
    other = FbgSensor(lay, HEART_WIRE, SensorConfig(noise_pm=2.0, seed=4)).measure(bent_state)
    assert np.array_equal(again.wavelength_shift_pm, same.wavelength_shift_pm)
    assert not np.allclose(again.wavelength_shift_pm, other.wavelength_shift_pm)


@pytest.mark.numerical
def test_temperature_drift_is_slow_with_the_configured_size(bent_state):
    lay = FibreLayout((1.0, 2.0))
    cfg = SensorConfig(noise_pm=0.0, drift_std_k=0.5, drift_time_constant_s=10.0, body_temperature_delta_k=0.0)
    sensor = FbgSensor(lay, HEART_WIRE, cfg)
    drift = np.array([sensor.measure(dataclasses.replace(bent_state, time_s=float(t))).temperature_delta_k[0]
                      for t in np.arange(0.0, 4000.0, 1.0)])
    assert abs(drift.std() / 0.5 - 1.0) < TOL['drift_std_rel']
    lag1 = np.corrcoef(drift[:-1], drift[1:])[0, 1]
    assert lag1 == pytest.approx(math.exp(-1.0 / 10.0), abs=0.03)      # Ornstein-Uhlenbeck, tau = 10 s
    # increments of an OU process sampled every dt: std sigma sqrt(1 - exp(-2 dt / tau)) (0.21 K here)
    assert np.diff(drift).std() == pytest.approx(0.5 * math.sqrt(1 - math.exp(-0.2)), rel=0.1)


@pytest.mark.unit
def test_state_of_another_wire_or_too_long_a_fibre_is_rejected(bent_state):
    with pytest.raises(ValueError, match='nodes'):
        FbgSensor(FibreLayout((1.0, 2.0)), dataclasses.replace(LIVER_WIRE, length_mm=200.0)).measure(bent_state)
    with pytest.raises(ValueError, match='beyond the wire'):
        FbgSensor(FibreLayout((1.0, 400.0)), HEART_WIRE)
    for bad in ({'noise_pm': -1.0}, {'twist_coupling': 1.5}, {'drift_time_constant_s': 0.0}):
        with pytest.raises(ValueError):
            SensorConfig(**bad)


# --------------------------------------------------------------------------- the sensor presets (models.py)
from guidewire_sim.core.sensors.models import (  # noqa: E402
    FbgArrayConfig,
    OfdrConfig,
    ShapeSensor,
    fbg_array_at,
    sensor_config,
    strain_ue,
)


@pytest.mark.unit
def test_fbg_array_preset_layout():
    lay = sensor_config('fbg-array').layout()
    d = np.asarray(lay.grating_tip_distance_mm)
    assert d[0] == 2.5 and np.allclose(np.diff(d[d <= 150.0]), 5.0) and np.allclose(np.diff(d[d >= 150.0]), 10.0)
    assert d[-1] <= 250.0 and lay.grating_length_mm == 4.0 and lay.n_gratings == 40
    assert d[0] - 0.5 * lay.grating_length_mm == 0.5                  # the fibre's termination
    assert lay.n_cores == 7 and np.allclose(lay.core_angles_deg, np.arange(0.0, 360.0, 60.0))
    assert sensor_config('fbg-array', spacing_mm=10.0).layout().n_gratings < lay.n_gratings


@pytest.mark.unit
@pytest.mark.parametrize('spacing, length', [(2.0, 1.0), (3.0, 2.0), (5.0, 4.0), (10.0, 4.0)])
def test_fbg_array_at_other_spacings_keeps_the_gaps(spacing, length):
    lay = fbg_array_at(spacing).layout()
    d = np.asarray(lay.grating_tip_distance_mm)
    assert lay.grating_length_mm == length and d[0] - 0.5 * length == 0.5
    assert np.diff(d).min() - length >= 1.0 - 1e-9
    with pytest.raises(ValueError):
        fbg_array_at(1.0)


@pytest.mark.unit
def test_ofdr_preset_gauges_are_contiguous_from_the_dead_zone():
    cfg = sensor_config('ofdr')
    lay = cfg.layout()
    d = np.asarray(lay.grating_tip_distance_mm)
    assert d[0] - 0.5 * cfg.gauge_pitch_mm == pytest.approx(cfg.end_dead_zone_mm)
    assert np.allclose(np.diff(d), cfg.gauge_pitch_mm) and lay.grating_length_mm == cfg.gauge_pitch_mm
    assert d[-1] + 0.5 * cfg.gauge_pitch_mm <= cfg.sensing_length_mm + 1e-9
    # 2 microstrain per gauge = 2e-6 * 1550 nm * (1 - 0.22) as a wavelength-equivalent shift
    assert cfg.noise_pm == pytest.approx(2.0 * 1.209, rel=1e-12)


@pytest.mark.unit
@pytest.mark.parametrize('make', [lambda: FbgArrayConfig(grating_length_mm=6.0), lambda: FbgArrayConfig(noise_pm=-1.0),
                                  lambda: OfdrConfig(gauge_pitch_mm=0.0), lambda: OfdrConfig(update_rate_hz=0.0),
                                  lambda: OfdrConfig(name='fbg-array'), lambda: sensor_config('luna')])
def test_bad_sensor_config_is_rejected(make):
    with pytest.raises(ValueError):
        make()


@pytest.mark.unit
def test_seven_core_strain_sign_and_angles():
    """A bend towards f1 compresses the core at 0 deg (inside) and stretches the one at 180 deg; the core at
    theta reads -r kappa cos(theta). A wrong angle or sign changes these numbers."""
    lay = sensor_config('fbg-array').layout()
    kappa = 0.1
    eps = core_strain(np.array([[kappa, 0.0]]), np.zeros(1), np.zeros(1), np.zeros(1), lay)[0]
    r = lay.core_offset_mm
    assert np.allclose(eps[:6], -r * kappa * np.cos(np.radians(np.arange(0.0, 360.0, 60.0))), atol=1e-15)
    assert eps[0] < 0 < eps[3] and eps[6] == 0.0
    eps2 = core_strain(np.array([[0.0, kappa]]), np.zeros(1), np.zeros(1), np.zeros(1), lay)[0]   # towards f2
    assert eps2[1] == pytest.approx(-r * kappa * math.sin(math.radians(60.0))) and eps2[4] > 0


@pytest.mark.numerical
def test_ofdr_noise_is_its_microstrain_spec(bent_state):
    cfg = OfdrConfig(noise_ue=2.0)
    sample = ShapeSensor(cfg, HEART_WIRE, seed=5).measure(bent_state)
    quiet = ShapeSensor(dataclasses.replace(cfg, noise_ue=0.0), HEART_WIRE, seed=5).measure(bent_state)
    lay = cfg.layout()
    noise = strain_ue(sample, lay) - strain_ue(quiet, lay)
    assert noise.size > 1000 and np.std(noise) == pytest.approx(2.0, rel=TOL['noise_std_rel'] * 3)


@pytest.mark.unit
def test_slow_sensor_holds_its_last_sample(bent_state):
    sensor = ShapeSensor(OfdrConfig(update_rate_hz=62.5), HEART_WIRE, seed=1)     # one sample per 16 ms
    first = sensor.measure(dataclasses.replace(bent_state, time_s=1.0))
    assert sensor.measure(dataclasses.replace(bent_state, time_s=1.01)) is first   # 10 ms later: held
    later = sensor.measure(dataclasses.replace(bent_state, time_s=1.02))            # 20 ms: a new one
    assert later is not first and later.time_s == pytest.approx(1.02)
    assert sensor.measure(dataclasses.replace(bent_state, time_s=0.0)) is not later  # time went back: new
    fast = ShapeSensor(FbgArrayConfig(update_rate_hz=1000.0), HEART_WIRE, seed=1)
    a = fast.measure(dataclasses.replace(bent_state, time_s=1.0))
    assert fast.measure(dataclasses.replace(bent_state, time_s=1.01)) is not a
