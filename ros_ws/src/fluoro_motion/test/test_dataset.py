"""Training-pair dataset (paper II-B.2): round trip of a small dataset, manifest, resume, determinism, CLI."""
from __future__ import annotations

import dataclasses
import json
import os

import numpy as np
import pytest
import torch

from fluoro_motion.core.dataset import (
    DatasetConfig,
    SampleMaker,
    config_from_dict,
    generate_dataset,
    load_shard,
    read_manifest,
    roi_grid,
    shard_name,
    truncate_polyline,
    wire_paths,
)
from guidewire_sim.core.imaging.carm import CArm
from guidewire_sim.core.imaging.drr import DRRConfig

torch.set_num_threads(1)

SMALL = DatasetConfig(seed=3, shard_size=2, image_binning=4, drr=DRRConfig(oversample=1),
                      wire_probability=0.5, noise_probability=0.5)


@pytest.fixture(scope='module')
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp('ds')
    summary = generate_dataset(out, 4, SMALL, workers=0, progress=False)
    return out, summary


@pytest.mark.unit
def test_round_trip_and_manifest(dataset):
    out, summary = dataset
    assert summary['shards'] == 2 and summary['shards_written'] == 2 and summary['samples_generated'] == 4
    m = read_manifest(out)
    assert m['complete'] and m['samples'] == 4 and m['samples_written'] == 4 and m['seed'] == 3
    assert [s['samples'] for s in m['shards']] == [2, 2] and [s['file'] for s in m['shards']] == [
        shard_name(0), shard_name(1)]
    carm = CArm(SMALL.carm.binned(4))
    np.testing.assert_allclose(m['P'], carm.P)
    assert m['image']['shape'] == [64, 64] and m['image']['mode'] == 'non-contrast'
    assert m['dvf']['grid'] == roi_grid().to_dict()
    assert config_from_dict(m['config']) == SMALL
    json.dumps(m)
    index = []
    for s in m['shards']:
        z = load_shard(out, s['index'])
        n = s['samples']
        assert z['images'].shape == (n, 64, 64) and z['images'].dtype == np.float16
        assert z['dvf'].shape == (n, 3, *roi_grid().shape_zyx) and z['dvf'].dtype == np.float16
        assert np.all(np.isfinite(z['images'].astype(float))) and np.all(np.isfinite(z['dvf'].astype(float)))
        assert np.all(z['min_jacobian'] > 0)
        mag = np.linalg.norm(z['dvf'].astype(float), axis=1)
        np.testing.assert_allclose(mag.reshape(n, -1).max(1), z['max_displacement_mm'], rtol=2e-3, atol=2e-2)
        assert np.all(np.abs(z['scale']) <= 1) and np.all(z['max_displacement_mm'] < 1.5 * 25.0)
        # images are line integrals of the abdomen: 0 (air) to ~6
        assert 3.0 < float(z['images'].astype(float).max()) < 8.0
        index += list(z['index'])
    assert index == [0, 1, 2, 3]


@pytest.mark.unit
def test_resume_skips_finished_shards_and_regenerates_identically(dataset):
    out, _ = dataset
    before = load_shard(out, 1)
    stamp = os.stat(out / shard_name(0)).st_mtime_ns
    again = generate_dataset(out, 4, SMALL, workers=0, progress=False)
    assert again['shards_skipped'] == 2 and again['shards_written'] == 0 and again['samples_generated'] == 0
    assert os.stat(out / shard_name(0)).st_mtime_ns == stamp
    os.remove(out / shard_name(1))
    (out / shard_name(1)).with_suffix('.npz.tmp').write_bytes(b'half written')     # an interrupted write
    redo = generate_dataset(out, 4, SMALL, workers=0, progress=False)
    assert redo['shards_skipped'] == 1 and redo['shards_written'] == 1
    after = load_shard(out, 1)
    for k in before:
        assert np.array_equal(before[k], after[k]), k
    assert read_manifest(out)['complete']


@pytest.mark.unit
def test_another_configuration_is_refused(dataset):
    out, _ = dataset
    with pytest.raises(ValueError, match='another configuration'):
        generate_dataset(out, 4, DatasetConfig(seed=4, shard_size=2, image_binning=4), workers=0, progress=False)
    with pytest.raises(ValueError, match='another configuration'):
        generate_dataset(out, 6, SMALL, workers=0, progress=False)


@pytest.mark.numerical
def test_stored_dvf_is_the_rendered_field_on_the_roi():
    """The ROI block cut from the field grid equals the rendered field sampled at the ROI nodes."""
    maker = SampleMaker(SMALL, [])
    f = maker.fields.sample(np.random.default_rng(0))
    roi = roi_grid()
    crop = f.dvf.values[maker._crop]
    pts = torch.tensor(roi.points_mm(), dtype=torch.float32)
    sampled = f.dvf.sample(pts).permute(3, 0, 1, 2)
    assert float((crop - sampled).abs().max()) < 1e-4
    assert float(crop.norm(dim=0).max()) > 0.1


@pytest.mark.unit
@pytest.mark.parametrize('anatomy', ['ybif', 'liver'])
def test_wire_paths_follow_the_tree(anatomy):
    from guidewire_sim.core.scenes import build_tree
    tree = build_tree(anatomy)
    paths = wire_paths(tree, 100.0)
    leaves = [b for b in tree.branches if b.id not in {c.parent for c in tree.branches}]
    assert len(paths) == len(leaves)
    ins, d = tree.insertion.point, tree.insertion.direction
    for (poly, s0), leaf in zip(paths, leaves):
        np.testing.assert_allclose(poly[0], ins - 100.0 * d, atol=1e-9)
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
        k = int(np.argmin(np.abs(s - s0)))
        np.testing.assert_allclose(poly[k], ins, atol=1e-9)
        np.testing.assert_allclose(poly[-1], leaf.points[-1])
        assert np.all(np.linalg.norm(np.diff(poly, axis=0), axis=1) < 10.0)   # no jumps between branches
        cut = truncate_polyline(poly, 123.4)
        assert np.linalg.norm(np.diff(cut, axis=0), axis=1).sum() == pytest.approx(123.4)


@pytest.mark.unit
def test_cli_dataset(tmp_path, capsys):
    from guidewire_bringup.cli import main
    out = tmp_path / 'cli'
    code = main(['motion', 'dataset', '--samples', '2', '--shard-size', '1', '--image-size', '64', '--workers', '0',
                 '--wire-probability', '0', '--sigma-mm', '30', '90', '--control-points', '2', '6', '--quiet', '--json',
                 '--out', str(out)])
    assert code == 0
    res = json.loads(capsys.readouterr().out)
    assert res['samples'] == 2 and res['shards'] == 2 and res['samples_per_s'] > 0
    field = read_manifest(out)['config']['field']
    assert field['sigma_mm'] == [30.0, 90.0] and field['control_points'] == [2, 6]
    for bad in (['--samples', '0'], ['--sigma-mm', '50', '20'], ['--control-points', '0', '4']):
        assert main(['motion', 'dataset', *bad, '--out', str(tmp_path / 'bad')]) == 2
        err = capsys.readouterr().err
        assert 'gwnav: error:' in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.slow
def test_worker_pool_matches_in_process(dataset, tmp_path):
    """Two spawned workers write the same shards as the in-process run (seeds do not depend on the workers)."""
    out, _ = dataset
    pooled = tmp_path / 'pool'
    generate_dataset(pooled, 4, SMALL, workers=2, progress=False)
    for i in range(2):
        a, b = load_shard(out, i), load_shard(pooled, i)
        for k in a:
            assert np.array_equal(a[k], b[k]), (i, k)


@pytest.mark.unit
def test_focus_box_and_static_bones_options_round_trip_and_validate():
    import dataclasses

    from fluoro_motion.core.dataset import FOCUS_BOX_MM, DatasetConfig, config_from_dict
    plain = dataclasses.replace(DatasetConfig(), focus_box_mm=None, static_bones=False)
    assert config_from_dict(plain.to_dict()) == plain
    assert config_from_dict(DatasetConfig().to_dict()).focus_box_mm == FOCUS_BOX_MM
    for bad in (((0, 0, 0), (0, 1, 1)), ((0, 0), (1, 1)), ((0, 0, float('nan')), (1, 1, 1))):
        with pytest.raises(ValueError, match='focus_box_mm'):
            dataclasses.replace(DatasetConfig(), focus_box_mm=bad)


@pytest.mark.unit
def test_default_focus_box_holds_the_liver_veins_with_margin():
    """The box was the liver tree's bounds + 30 mm when the shipped weights were trained; the tree grown with
    straight approaches since then comes to 15 mm of its top (the weights' box stays as it was trained)."""
    from fluoro_motion.core.dataset import FOCUS_BOX_MM
    from guidewire_sim.core.scenes import build_tree
    lo, hi = build_tree('liver').bounds()
    assert np.all(np.asarray(FOCUS_BOX_MM[0]) <= lo - 10.0) and np.all(np.asarray(FOCUS_BOX_MM[1]) >= hi + 10.0)


@pytest.mark.unit
def test_prior_samples_are_flagged_and_no_prior_draws_nothing_more(tmp_path):
    from fluoro_motion.core.breathing_prior import BreathingPriorConfig
    with_prior = dataclasses.replace(SMALL, seed=5, prior=BreathingPriorConfig(probability=0.5, weight_maps=1))
    assert config_from_dict(with_prior.to_dict()) == with_prior
    generate_dataset(tmp_path / 'p', 6, with_prior, workers=0, progress=False)
    flags = np.concatenate([load_shard(tmp_path / 'p', i)['prior'] for i in range(3)])
    assert flags.any() and not flags.all()
    shard = load_shard(tmp_path / 'p', int(np.flatnonzero([load_shard(tmp_path / 'p', i)['prior'].any()
                                                           for i in range(3)])[0]))
    k = int(np.flatnonzero(shard['prior'])[0])
    assert shard['scale'][k] == 0.0 and shard['mean_displacement_mm'][k] > 0.5 and shard['min_jacobian'][k] > 0
    # probability 0 (the default) draws exactly the samples of a dataset made before the prior existed
    a = SampleMaker(SMALL).shard(0, 0, 2)
    b = SampleMaker(dataclasses.replace(SMALL, prior=BreathingPriorConfig(probability=0.0))).shard(0, 0, 2)
    assert np.array_equal(a['dvf'], b['dvf']) and not a['prior'].any()
