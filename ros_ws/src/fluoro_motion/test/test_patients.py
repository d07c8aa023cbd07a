"""Held-out breathing patients (issue 40): the generator's ranges, determinism and irregularity, the patient field
against the plain breathing model, the patients' sequences, and ``gwnav motion eval --patients`` bad arguments."""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from fluoro_motion.core.patients import (
    MAX_TEST_PATIENTS,
    TEST_PATIENT_SEED_BASE,
    PatientBreathingField,
    PatientFamilyConfig,
    held_out_patient,
    patient_seed,
)
from guidewire_sim.core.anatomy.motion_models import BreathingConfig, BreathingField, WeightMap

torch.set_num_threads(1)
CORE = Path(__file__).resolve().parents[1] / 'fluoro_motion' / 'core'
N_PATIENTS = 400


def _synthetic_field(patient) -> PatientBreathingField:
    """The patient's field on a small synthetic weight map (no CT): w rises along x, flat along y and z."""
    w = np.clip(np.linspace(0.0, 1.2, 12), 0, 1)[:, None, None] * np.ones((12, 12, 12))
    index_from_patient = np.diag([0.1, 0.1, 0.1, 1.0])
    weight = WeightMap(w, index_from_patient, 1, 1.0)
    return PatientBreathingField(weight, 50.0, -50.0, patient)


@pytest.fixture(scope='module')
def cohort():
    return [held_out_patient(i) for i in range(N_PATIENTS)]


@pytest.mark.unit
def test_patients_respect_the_family_ranges(cohort):
    f = PatientFamilyConfig()
    amp = np.array([p.amplitude_mm for p in cohort])
    assert np.all((np.abs(amp[:, 0]) >= f.amplitude_lr_mm[0]) & (np.abs(amp[:, 0]) <= f.amplitude_lr_mm[1]))
    assert np.all((amp[:, 1] >= f.amplitude_ap_mm[0]) & (amp[:, 1] <= f.amplitude_ap_mm[1]))
    assert np.all((-amp[:, 2] >= f.amplitude_is_mm[0]) & (-amp[:, 2] <= f.amplitude_is_mm[1]))   # inhale: -z
    assert (amp[:, 0] > 0).any() and (amp[:, 0] < 0).any()            # LR either way
    periods = np.array([p.period_s for p in cohort])
    assert periods.min() >= 3.0 and periods.max() <= 6.0 and periods.max() - periods.min() > 2.5
    lags = np.array([p.axis_lag_s for p in cohort])
    assert np.all(lags[:, :2] >= 0.0) and np.all(lags[:, :2] <= 0.8) and np.all(lags[:, 2] == 0.0)
    assert lags[:, :2].max() > 0.7                                    # the range is used, not one value
    # the draws cover their ranges (uniform: every quarter of a range is hit by 400 patients)
    for values, (lo, hi) in ((np.abs(amp[:, 0]), f.amplitude_lr_mm), (amp[:, 1], f.amplitude_ap_mm),
                             (-amp[:, 2], f.amplitude_is_mm), (periods, f.period_s)):
        hist, _ = np.histogram(values, bins=4, range=(lo, hi))
        assert hist.min() > 0.1 * len(values)
    for p in cohort[:50]:
        periods_s, depths = p.cycles(200)
        assert np.all(np.abs(periods_s / p.period_s - 1.0) <= f.period_variation + 1e-12)
        assert np.all(np.abs(depths - 1.0) <= f.depth_variation + 1e-12)
        # slow drift: a few mm over a minute, bounded
        t = np.linspace(0.0, 60.0, 121)
        assert np.abs(p.drift_mm(t)).max() <= f.drift_mm_per_min[1] * 1.0 + 1e-9
        assert np.abs(p.drift_mm(np.linspace(0, 3600, 2000))).max() <= (
            f.drift_mm_per_min[1] / 60 * f.drift_period_s[1] / (2 * math.pi) + 1e-9)


@pytest.mark.unit
def test_patients_are_deterministic_in_their_reserved_seeds(cohort):
    assert held_out_patient(7) == cohort[7] and held_out_patient(7).to_dict() == cohort[7].to_dict()
    np.testing.assert_array_equal(held_out_patient(7).cycles()[0], cohort[7].cycles()[0])
    assert [p.seed for p in cohort[:3]] == [10_000, 10_001, 10_002] == [patient_seed(i) for i in range(3)]
    assert TEST_PATIENT_SEED_BASE == 10_000 and MAX_TEST_PATIENTS == 10_000
    assert len({p.amplitude_mm for p in cohort}) == len(cohort)
    for bad in (-1, MAX_TEST_PATIENTS, 1.5):
        with pytest.raises(ValueError):
            held_out_patient(bad)
    json.dumps(cohort[0].to_dict())


@pytest.mark.unit
def test_no_training_code_uses_the_test_patients():
    """The patients' seeds are kept for testing: the training-side modules never import the generator."""
    for name in ('dataset.py', 'random_fields.py', 'training.py', 'network.py', 'loss.py'):
        text = (CORE / name).read_text()
        assert 'patients' not in text and 'TEST_PATIENT' not in text, name


@pytest.mark.unit
def test_bad_family_config():
    for kw in ({'amplitude_is_mm': (25.0, 8.0)}, {'period_s': (0.0, 4.0)}, {'period_variation': 0.8},
               {'depth_variation': -0.1}, {'axis_lag_s': (0.0, float('nan'))}, {'lujan_n': 0},
               {'drift_mm_per_min': (1.0,)}):
        with pytest.raises(ValueError):
            PatientFamilyConfig(**kw)


@pytest.mark.numerical
def test_a_regular_patient_is_the_plain_breathing_field():
    """LR 0, no lag, no irregularity, no drift: the patient's field equals BreathingField with the same amplitudes,
    period and phase (built here by hand, not through ``breathing_config``)."""
    family = PatientFamilyConfig(amplitude_lr_mm=(0.0, 0.0), axis_lag_s=(0.0, 0.0), period_variation=0.0,
                                 depth_variation=0.0, drift_mm_per_min=(0.0, 0.0))
    pts = np.random.default_rng(0).uniform(-60, 60, (40, 3))
    for i in (0, 5, 11):
        p = held_out_patient(i, family)
        assert p.amplitude_mm[0] == 0.0
        field = _synthetic_field(p)
        plain = BreathingField(field.weight, 50.0, -50.0,
                               BreathingConfig(period_s=p.period_s, phase_s=p.start_phase * p.period_s,
                                               amplitude_mm=(0.0, p.amplitude_mm[1], p.amplitude_mm[2])))
        for t in np.linspace(-7.0, 130.0, 97):
            np.testing.assert_allclose(field.weights(float(t)), plain.weights(float(t)), atol=1e-9)
            np.testing.assert_allclose(field.displacement(pts, float(t)), plain.displacement(pts, float(t)),
                                       atol=1e-9)
        np.testing.assert_allclose(field.modes(pts), plain.modes(pts))      # the simulator's spatial modes
        t = np.linspace(0, 20, 50)
        np.testing.assert_allclose(field.level(t), plain.level(t), atol=1e-9)


@pytest.mark.numerical
def test_irregular_patients_have_cycles_of_different_length_and_depth():
    """Measured on the weights themselves: the times of the IS inhale peaks and their heights vary."""
    p = held_out_patient(3)
    field = _synthetic_field(p)
    t = np.arange(0.0, 60.0, 0.01)
    w = np.array([field.weights(float(s))[2] for s in t])
    peaks = np.flatnonzero((w[1:-1] > w[:-2]) & (w[1:-1] >= w[2:]) & (w[1:-1] > -p.ct_level + 0.5)) + 1
    intervals = np.diff(t[peaks])
    assert len(intervals) >= 8
    assert intervals.max() - intervals.min() > 0.1 * p.period_s
    assert abs(intervals.mean() / p.period_s - 1.0) < 0.1
    heights = w[peaks]
    assert heights.max() - heights.min() > 0.05
    # the axes lag IS, and the weights are continuous and stay within their bounds
    lag = p.axis_lag_s[1]
    w_ap = np.array([field.weights(float(s))[1] for s in t])
    shift = np.argmax([np.dot(w - w.mean(), np.roll(w_ap - w_ap.mean(), -k)) for k in range(0, 150)])
    assert abs(shift * 0.01 - lag) < 0.05
    assert np.abs(np.diff(w)).max() < 0.05
    assert np.abs(w).max() <= field.weight_bounds[2]
    # not the regular field of the same parameters
    plain = BreathingField(field.weight, 50.0, -50.0, p.breathing_config())
    assert np.abs(w - np.array([plain.weights(float(s))[2] for s in t])).max() > 0.05


@pytest.fixture(scope='module')
def patient_sequence(tmp_path_factory):
    from fluoro_motion.core.testseq import BreathingSequenceConfig, build_patient_sequence, patient_sequence_config
    from guidewire_sim.core.imaging.drr import DRRConfig
    out = tmp_path_factory.mktemp('patient')
    p = held_out_patient(1)
    cfg = patient_sequence_config(BreathingSequenceConfig(frames=3, cycles=0.75, image_binning=4,
                                                          drr=DRRConfig(oversample=1)), p)
    build_patient_sequence(out, p, cfg, progress=False)
    return out, p, cfg


@pytest.mark.slow
@pytest.mark.numerical
def test_patient_sequence_is_the_patient_field(patient_sequence):
    from fluoro_motion.core.testseq import load_test_sequence, patient_sequence_is_current
    out, p, cfg = patient_sequence
    manifest, a = load_test_sequence(out)
    assert cfg.seed == p.seed and manifest['seed'] == p.seed
    assert manifest['motion']['patient'] == p.to_dict() and manifest['motion']['model'] == 'PatientBreathingField'
    np.testing.assert_allclose(a['times_s'], np.arange(3) * 0.75 * p.period_s / 3)
    field = p.field()
    rest = a['centerlines_rest_mm']
    for i, t in enumerate(a['times_s']):
        np.testing.assert_allclose(a['centerlines_mm'][i], rest + field.displacement(rest, float(t)), atol=1e-9)
    assert manifest['motion']['jacobian']['min'] > 0
    assert patient_sequence_is_current(out, p, cfg)
    assert not patient_sequence_is_current(out, held_out_patient(2), cfg)
    assert not patient_sequence_is_current(out, p, dataclasses.replace(cfg, frames=4))


@pytest.mark.slow
@pytest.mark.numerical
def test_the_default_sequence_is_rendered_as_before(tmp_path):
    """The refactored renderer gives the frames the original loop gave, bit for bit: the field on the 8 mm grid,
    ``SlabProjector.render`` and quantum noise from one generator seeded with the config's seed."""
    from fluoro_motion.core.dataset import field_grid, roi_grid
    from fluoro_motion.core.testseq import BreathingSequenceConfig, build_test_sequence, load_test_sequence
    from guidewire_sim.core.imaging.carm import CArm
    from guidewire_sim.core.imaging.drr import DisplacementGrid, DRRConfig, SlabProjector, ct_attenuation
    from guidewire_sim.core.imaging.fluoro_image import photons_per_pixel, quantum_noise
    c = BreathingSequenceConfig(frames=2, cycles=0.5, image_binning=4, drr=DRRConfig(oversample=1), seed=3)
    manifest = build_test_sequence(tmp_path, c, progress=False)
    _, a = load_test_sequence(tmp_path)
    assert manifest['motion']['model'] == 'BreathingField' and 'jacobian' not in manifest['motion']
    assert manifest['motion']['config'] == json.loads(json.dumps(dataclasses.asdict(BreathingConfig())))
    carm = CArm(c.carm.binned(c.image_binning))
    vol = ct_attenuation(c.drr)
    projector = SlabProjector(carm, vol, c.drr)
    fgrid = field_grid(vol.corners_mm(), roi_grid(c.carm.isocenter_mm))
    field = BreathingField.from_ct()
    gen = torch.Generator().manual_seed(3)
    for i, t in enumerate(np.arange(2) * (0.5 * 4.0 / 2)):
        u = np.einsum('k,knj->nj', field.weights(float(t)), field.modes(fgrid.points_mm().reshape(-1, 3)))
        u = u.astype(np.float32)
        u = np.ascontiguousarray(np.moveaxis(u.reshape(*fgrid.shape_zyx, 3), -1, 0))
        img = projector.render(DisplacementGrid(torch.from_numpy(u), fgrid))
        noisy = quantum_noise(img, photons_per_pixel(carm, c.dose_per_mm2), gen).numpy()
        np.testing.assert_array_equal(a['images_clean'][i], img.numpy())
        np.testing.assert_array_equal(a['images'][i], noisy)


@pytest.mark.unit
@pytest.mark.parametrize('argv, expect', [
    (['--patients', '-1'], '--patients must be in'),
    (['--patients', 'nan'], 'argument --patients'),
    (['--patients', '2.5'], 'argument --patients'),
    (['--patients', '20000'], '--patients must be in'),
    (['--patients', '2', '--patient-frames', '0'], '--patient-frames must be in'),
    (['--patients', '2', '--patient-frames', 'nan'], 'argument --patient-frames'),
    (['--patients', '2', '--patients-dir', 'FILE'], 'not a folder'),
])
def test_eval_patients_bad_arguments(tmp_path, capsys, argv, expect):
    from guidewire_bringup.cli import main
    (tmp_path / 'a_file').write_text('x')
    argv = [str(tmp_path / 'a_file') if a == 'FILE' else a for a in argv]
    try:
        code = main(['motion', 'eval', '--out', str(tmp_path / 'out'), *argv])
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith('gwnav: error:') and expect in err[0], err
    assert not (tmp_path / 'out').exists()
