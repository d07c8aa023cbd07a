"""Breathing test sequence (paper III-B): frames, ground-truth field, centerlines and mesh from the breathing model."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from fluoro_motion.core.dataset import roi_grid
from fluoro_motion.core.testseq import BreathingSequenceConfig, build_test_sequence, load_test_sequence
from guidewire_sim.core.imaging.carm import CArm
from guidewire_sim.core.imaging.drr import DRRConfig

torch.set_num_threads(1)

CFG = BreathingSequenceConfig(frames=3, cycles=0.75, image_binning=4, drr=DRRConfig(oversample=1))


@pytest.fixture(scope='module')
def sequence(tmp_path_factory):
    out = tmp_path_factory.mktemp('seq')
    build_test_sequence(out, CFG, progress=False)
    return out


@pytest.mark.numerical
def test_sequence_ground_truth_is_the_breathing_model(sequence):
    from guidewire_sim.core.anatomy.motion_models import BreathingField
    from guidewire_sim.core.anatomy.tree import VesselTree
    manifest, a = load_test_sequence(sequence)
    f, period = 3, manifest['period_s']
    assert manifest['frames'] == f and a['images'].shape == (f, 64, 64) and a['images_clean'].shape == (f, 64, 64)
    np.testing.assert_allclose(a['times_s'], np.arange(f) * 0.75 * period / f)
    np.testing.assert_allclose(manifest['P'], CArm(CFG.carm.binned(4)).P)
    assert manifest['dvf']['grid'] == roi_grid().to_dict()
    field = BreathingField.from_ct()
    tree = VesselTree.load(sequence / 'anatomy.json')
    rest = a['centerlines_rest_mm']
    np.testing.assert_allclose(tree.all_points(), rest, atol=1e-5)       # the JSON file rounds to 1e-6 mm
    assert a['centerline_branch'].shape == (len(rest),)
    for i, t in enumerate(a['times_s']):
        np.testing.assert_allclose(a['centerlines_mm'][i], rest + field.displacement(rest, float(t)), atol=1e-9)
        v = a['mesh_rest_mm']
        np.testing.assert_allclose(a['mesh_vertices_mm'][i], v + field.displacement(v, float(t)), atol=1e-9)
        pts = roi_grid().points_mm().reshape(-1, 3)
        want = field.displacement(pts, float(t)).reshape(*roi_grid().shape_zyx, 3)
        np.testing.assert_allclose(np.moveaxis(a['dvf'][i], 0, -1), want, atol=1e-4)
    # the frames change with the breathing; noise leaves the mean of the image
    assert np.abs(a['images_clean'][1] - a['images_clean'][0]).mean() > 5e-3
    assert abs(float(a['images'].mean() - a['images_clean'].mean())) < 0.01
    d = manifest['displacement']['centerlines']
    mags = np.linalg.norm(a['centerlines_mm'] - rest, axis=-1)
    assert d['mean_mm'] == pytest.approx(float(mags.mean())) and d['mean_mm'] > 3.0
    assert a['mesh_faces'].max() < len(a['mesh_rest_mm'])
    json.dumps(manifest)


@pytest.mark.unit
def test_bad_sequence_input():
    with pytest.raises(ValueError):
        BreathingSequenceConfig(frames=0)
    with pytest.raises(ValueError):
        BreathingSequenceConfig(cycles=-1.0)
    with pytest.raises(ValueError):
        BreathingSequenceConfig(image_binning=3)
