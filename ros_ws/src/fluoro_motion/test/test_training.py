"""Training loop, model files, centerline update and the test-sequence evaluation of the motion network."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from fluoro_motion.core.dataset import DatasetConfig, generate_dataset
from fluoro_motion.core.evaluation import evaluate_sequence, plot_sequence
from fluoro_motion.core.field_sampling import VoxelGrid
from fluoro_motion.core.model_io import MotionPredictor, load_model, save_model
from fluoro_motion.core.network import MotionNet, MotionNetConfig
from fluoro_motion.core.testseq import BreathingSequenceConfig, build_test_sequence, load_test_sequence
from fluoro_motion.core.training import TrainConfig, read_log, train

TINY_NET = MotionNetConfig(image_hw=(64, 64), encoder_width=0.125, decoder_width=0.5)
TINY_TRAIN = TrainConfig(epochs=2, batch_size=2, val_shards=1, val_samples=2, eval_every_steps=2,
                         log_every_steps=1, checkpoint_every_steps=1, warmup_steps=1)


@pytest.fixture(scope='module')
def tiny_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp('ds')
    config = dataclasses.replace(DatasetConfig(), seed=5, shard_size=2, image_binning=4)
    generate_dataset(out, 6, config, workers=0, progress=False)
    return out


@pytest.fixture(scope='module')
def tiny_sequence(tmp_path_factory):
    out = tmp_path_factory.mktemp('seq')
    build_test_sequence(out, BreathingSequenceConfig(frames=6, cycles=1.0, image_binning=4), progress=False)
    return out


@pytest.mark.unit
def test_learning_rate_schedule():
    c = TrainConfig(lr=1e-3, warmup_steps=10, lr_final_fraction=0.1)
    assert c.learning_rate(0, 110) == pytest.approx(1e-4)
    assert c.learning_rate(9, 110) == pytest.approx(1e-3)
    assert c.learning_rate(10, 110) == pytest.approx(1e-3)
    assert c.learning_rate(60, 110) == pytest.approx(0.55e-3)
    assert c.learning_rate(110, 110) == pytest.approx(1e-4)
    lrs = [c.learning_rate(s, 110) for s in range(10, 111)]
    assert all(a >= b for a, b in zip(lrs, lrs[1:]))


@pytest.mark.unit
@pytest.mark.parametrize('kwargs', [dict(epochs=0), dict(batch_size=0), dict(val_shards=0), dict(lr=-1.0),
                                    dict(lr_final_fraction=0.0), dict(seed=-1)])
def test_train_config_rejects(kwargs):
    with pytest.raises(ValueError):
        TrainConfig(**kwargs)


@pytest.mark.unit
def test_train_resume_matches_uninterrupted_run(tiny_dataset, tmp_path):
    full = train(tiny_dataset, tmp_path / 'full', TINY_TRAIN, TINY_NET, progress=False)
    assert full['complete'] and full['step'] == full['total_steps'] == 4     # 4 training samples, batch 2, 2 epochs
    for name in ('checkpoint.pt', 'best.pt', 'final.pt', 'log.csv', 'loss.png', 'training.json'):
        assert (tmp_path / 'full' / name).is_file(), name
    cols = read_log(tmp_path / 'full' / 'log.csv')
    assert list(cols['step']) == [1, 2, 3, 4]
    assert np.all(np.isfinite(cols['train_loss_mm2']))
    assert np.isfinite(cols['val_tre_inplane_mm']).sum() == 2                 # validated at steps 2 and 4
    part = train(tiny_dataset, tmp_path / 'split', TINY_TRAIN, TINY_NET, stop_after_steps=3, progress=False)
    assert not part['complete'] and part['step'] == 3 and not (tmp_path / 'split' / 'final.pt').exists()
    rest = train(tiny_dataset, tmp_path / 'split', TINY_TRAIN, TINY_NET, progress=False)
    assert rest['complete'] and rest['step'] == 4
    a, _ = load_model(tmp_path / 'full' / 'final.pt')
    b, _ = load_model(tmp_path / 'split' / 'final.pt')
    for (ka, va), (kb, vb) in zip(a.state_dict().items(), b.state_dict().items()):
        assert ka == kb
        torch.testing.assert_close(va, vb, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match='different configuration'):
        train(tiny_dataset, tmp_path / 'split', dataclasses.replace(TINY_TRAIN, lr=1e-3), TINY_NET, progress=False)
    # fine-tuning starts from the given weights and records them
    tuned = train(tiny_dataset, tmp_path / 'tuned', TINY_TRAIN, TINY_NET, stop_after_steps=0, progress=False,
                  init_from=tmp_path / 'full' / 'final.pt')
    assert tuned['init_from']['path'].endswith('final.pt') and tuned['step'] == 0
    start = torch.load(tmp_path / 'tuned' / 'checkpoint.pt', weights_only=False)['model']
    for k, v in a.state_dict().items():
        torch.testing.assert_close(start[k], v)
    with pytest.raises(ValueError, match='architecture differs'):
        train(tiny_dataset, tmp_path / 'other', TINY_TRAIN, dataclasses.replace(TINY_NET, decoder_width=0.25),
              progress=False, init_from=tmp_path / 'full' / 'final.pt')


@pytest.mark.unit
def test_train_rejects_mismatched_network(tiny_dataset, tmp_path):
    with pytest.raises(ValueError, match='does not match the dataset'):
        train(tiny_dataset, tmp_path, TINY_TRAIN, dataclasses.replace(TINY_NET, image_hw=(128, 128)), progress=False)


def _tiny_model(seed=0) -> MotionNet:
    torch.manual_seed(seed)
    from fluoro_motion.core.dataset import MOTION_VIEW, roi_grid
    from guidewire_sim.core.imaging.carm import CArm
    grid = VoxelGrid.from_dict(roi_grid().to_dict())
    return MotionNet(TINY_NET, CArm(MOTION_VIEW.binned(4)).P, grid).eval()


@pytest.mark.unit
def test_model_file_round_trip_and_bad_files(tmp_path):
    model = _tiny_model()
    path = save_model(tmp_path / 'm.pt', model, {'command': 'test', 'seed': 0})
    loaded, prov = load_model(path)
    assert prov == {'command': 'test', 'seed': 0}
    image = torch.rand(1, 1, 64, 64)
    with torch.no_grad():
        torch.testing.assert_close(loaded(image), model(image))
    (tmp_path / 'junk.pt').write_bytes(b'not a model')
    with pytest.raises(ValueError, match='not a readable model file'):
        load_model(tmp_path / 'junk.pt')
    torch.save({'format': 'something-else'}, tmp_path / 'other.pt')
    with pytest.raises(ValueError, match='gwnav-motion-net/1'):
        load_model(tmp_path / 'other.pt')
    with pytest.raises(ValueError, match='no such model file'):
        load_model(tmp_path / 'missing.pt')


@pytest.mark.unit
def test_predictor_drops_the_along_ray_component_and_checks_input():
    predictor = MotionPredictor(_tiny_model())
    field = predictor.predict(np.random.default_rng(0).random((64, 64)))
    rays = predictor._in_plane.rays[0]
    assert float((field * rays).sum(0).abs().max()) < 1e-5
    raw = MotionPredictor(predictor.model, along_ray='keep').predict(np.random.default_rng(0).random((64, 64)))
    assert float((raw * rays).sum(0).abs().max()) > 1e-3
    with pytest.raises(ValueError, match='64 x 64'):
        predictor.predict(np.zeros((32, 32)))
    bad = np.zeros((64, 64))
    bad[3, 3] = np.nan
    with pytest.raises(ValueError, match='non-finite'):
        predictor.predict(bad)


@pytest.mark.unit
def test_update_tree_moves_points_and_keeps_ids():
    from guidewire_sim.core.scenes import build_tree
    predictor = MotionPredictor(_tiny_model())
    tree = build_tree('liver')
    shift = torch.tensor([1.5, -2.0, 3.0]).view(3, 1, 1, 1)
    field = shift.expand(3, *predictor.grid.torch_shape).clone()
    moved = predictor.update_tree(tree, field)
    assert [b.id for b in moved.branches] == [b.id for b in tree.branches]
    assert [b.parent for b in moved.branches] == [b.parent for b in tree.branches]
    np.testing.assert_allclose(moved.all_points(), tree.all_points() + shift.view(3).numpy(), atol=1e-9)
    np.testing.assert_allclose(moved.insertion.point, np.asarray(tree.insertion.point) + shift.view(3).numpy(),
                               atol=1e-9)
    assert [t.branch for t in moved.targets] == [t.branch for t in tree.targets]
    # outside the network's grid nothing moves (its border value is no estimate)
    far = predictor.grid.upper_mm + 50.0
    np.testing.assert_allclose(predictor.displace(field, far[None]), far[None], atol=1e-12)


class _TruthPredictor(MotionPredictor):
    """Returns the sequence's true ROI-grid field for each frame (looked up by the image): TRE must be ~0."""

    def __init__(self, model, arrays):
        super().__init__(model, along_ray='keep')
        self.lookup = {arrays['images'][i].tobytes(): torch.from_numpy(arrays['dvf'][i])
                       for i in range(len(arrays['images']))}

    def predict(self, image):
        return self.lookup[np.asarray(image).tobytes()]


@pytest.mark.numerical
def test_evaluation_with_the_true_field_has_near_zero_tre(tiny_sequence, tmp_path):
    manifest, arrays = load_test_sequence(tiny_sequence)
    result = evaluate_sequence(_TruthPredictor(_tiny_model(), arrays), tiny_sequence, timing_repeats=0)
    # the only error left is trilinear interpolation of the smooth breathing field on the 8 mm grid
    assert result['tre_centerline_mm']['mean'] < 0.15
    assert result['tre_mesh_mm']['mean'] < 0.15
    disp = manifest['displacement']['centerlines']
    assert result['mean_displacement_mm']['centerline']['mean'] == pytest.approx(disp['mean_mm'], rel=1e-9)
    assert set(result['tre_axis_mm']) == {'LR', 'AP', 'IS'}
    json.dumps({k: v for k, v in result.items() if k != '_arrays'})
    png = plot_sequence(result, tmp_path / 'fig.png')
    assert png.stat().st_size > 10_000


@pytest.mark.unit
def test_evaluation_with_a_zero_field_equals_the_displacement(tiny_sequence):
    class Zero(MotionPredictor):
        def predict(self, image):
            return torch.zeros(3, *self.grid.torch_shape)
    result = evaluate_sequence(Zero(_tiny_model()), tiny_sequence, frames=[1, 4], timing_repeats=2)
    _, arrays = load_test_sequence(tiny_sequence)
    d = np.linalg.norm(arrays['centerlines_mm'][[1, 4]] - arrays['centerlines_rest_mm'][None], axis=-1)
    assert result['tre_centerline_mm']['mean'] == pytest.approx(d.mean(), rel=1e-9)
    assert result['frames'] == 2 and result['inference_ms'] > 0


@pytest.mark.unit
def test_evaluation_rejects_another_carm_pose(tmp_path):
    seq = tmp_path / 'frontal'
    from guidewire_sim.core.imaging.carm import CArmConfig
    build_test_sequence(seq, BreathingSequenceConfig(frames=1, image_binning=4, carm=CArmConfig()), progress=False)
    with pytest.raises(ValueError, match='another C-arm pose'):
        evaluate_sequence(MotionPredictor(_tiny_model()), seq, timing_repeats=0)


@pytest.mark.unit
def test_prior_samples_take_the_whole_loss_and_the_best_checkpoint_is_chosen_on_it(tmp_path):
    from fluoro_motion.core.breathing_prior import BreathingPriorConfig
    from fluoro_motion.core.training import InMemoryDataset
    config = dataclasses.replace(DatasetConfig(), seed=6, shard_size=2, image_binning=4,
                                 prior=BreathingPriorConfig(probability=0.5, weight_maps=1))
    generate_dataset(tmp_path / 'ds', 6, config, workers=0, progress=False)
    data = InMemoryDataset(tmp_path / 'ds', val_shards=1)
    assert data.has_prior and not data.prior.all()
    summary = train(tmp_path / 'ds', tmp_path / 'run', TINY_TRAIN, TINY_NET, progress=False)
    assert summary['selected_on'] == 'val_tre_mm' and np.isfinite(summary['best_validation'])
    model, prov = load_model(tmp_path / 'run' / 'best.pt')
    assert prov['dataset']['config']['prior']['probability'] == 0.5
    # one view: the along-ray output is dropped whatever the data (validation: the prior teaches it nothing)
    assert MotionPredictor(model).along_ray == 'zero' and MotionPredictor(model, along_ray='keep').along_ray == 'keep'
    with pytest.raises(ValueError, match='along_ray'):
        MotionPredictor(model, along_ray='sometimes')


@pytest.mark.unit
def test_biplane_dataset_network_training_and_evaluation(tmp_path):
    from fluoro_motion.core.dataset import MOTION_VIEW, load_shard
    from fluoro_motion.core.network import fuse_views
    frontal = dataclasses.replace(MOTION_VIEW, lao_deg=0.0)
    one = dataclasses.replace(DatasetConfig(), seed=7, shard_size=2, image_binning=4)
    two = dataclasses.replace(one, carm_b=frontal)
    generate_dataset(tmp_path / 'one', 4, one, workers=0, progress=False)
    generate_dataset(tmp_path / 'two', 4, two, workers=0, progress=False)
    a, b = load_shard(tmp_path / 'one', 0), load_shard(tmp_path / 'two', 0)
    # the first view's frames are those of the single-view dataset; the second view sees the same motion otherwise
    assert np.array_equal(a['images'], b['images']) and np.array_equal(a['dvf'], b['dvf'])
    assert b['images_b'].shape == b['images'].shape and not np.allclose(b['images_b'], b['images'])
    # single-view weights start a biplane network: both views from the one encoder
    single = train(tmp_path / 'one', tmp_path / 'run1', dataclasses.replace(TINY_TRAIN, epochs=1), TINY_NET,
                   progress=False)
    bi_net = dataclasses.replace(TINY_NET, views=2)
    summary = train(tmp_path / 'two', tmp_path / 'run2', dataclasses.replace(TINY_TRAIN, epochs=1), bi_net,
                    progress=False, init_from=tmp_path / 'run1' / 'final.pt')
    assert single['selected_on'] == 'val_tre_inplane_mm' and summary['selected_on'] == 'val_tre_mm'
    assert summary['init_from']['views'] == 1
    predictor = MotionPredictor.load(tmp_path / 'run2' / 'final.pt')
    assert predictor.views == 2 and predictor.along_ray == 'keep' and predictor.P_b is not None
    frame = np.random.default_rng(0).random((64, 64))
    assert predictor.predict(frame, frame).shape == (3, *predictor.grid.torch_shape)
    with pytest.raises(ValueError, match='second view'):
        predictor.predict(frame)
    with pytest.raises(ValueError, match='along_ray'):
        MotionPredictor(predictor.model, along_ray='zero')
    # the evaluation renders the second view and refuses a single-view sequence
    seq1, seq2 = tmp_path / 'seq1', tmp_path / 'seq2'
    cfg = BreathingSequenceConfig(frames=3, cycles=1.0, image_binning=4)
    build_test_sequence(seq1, cfg, progress=False)
    build_test_sequence(seq2, dataclasses.replace(cfg, carm_b=frontal), progress=False)
    assert np.array_equal(load_test_sequence(seq1)[1]['images'], load_test_sequence(seq2)[1]['images'])
    assert np.isfinite(evaluate_sequence(predictor, seq2, timing_repeats=1)['tre_centerline_mm']['mean'])
    with pytest.raises(ValueError, match='second view'):
        evaluate_sequence(predictor, seq1, timing_repeats=0)
    # fusion: a voxel seen by one view keeps that view's features, one seen by both gets their mean
    va, vb = torch.full((1, 1, 2), 2.0), torch.full((1, 1, 2), 4.0)
    fa, fb = torch.tensor([[[1.0, 1.0]]]), torch.tensor([[[0.0, 1.0]]])
    assert torch.equal(fuse_views([va * fa, vb * fb], [fa, fb]), torch.tensor([[[2.0, 3.0]]]))
