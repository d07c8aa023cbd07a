"""The shipped motion network: loadable, its provenance complete, and its accuracy on the breathing test sequence.

The thresholds sit a margin above what the shipped weights measured (models/README.md), so a regression of the
network, the renderer, the test sequence or the evaluation shows up here."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from fluoro_motion.cli import DEFAULT_MODEL
from fluoro_motion.core.inference import native_bf16
from fluoro_motion.core.model_io import MotionPredictor, load_model
from fluoro_motion.core.network import weights_bytes
from fluoro_motion.core.testseq import load_test_sequence

#: measured on the 10 evenly spaced frames below: 1.55 mm at 10.87 mm displacement (models/README.md); + margin
#: (the stage-3 weights measured 1.76 mm there, stage 2 2.02 mm, stage 1 3.82 mm: all would fail)
MAX_TRE_CENTERLINE_MM = 1.7
MIN_CORRECTION_FRACTION = 0.16     # TRE must stay below this fraction of the uncorrected displacement (0.143)


@pytest.mark.unit
def test_shipped_model_loads_with_its_provenance():
    model, prov = load_model(DEFAULT_MODEL)
    assert DEFAULT_MODEL.stat().st_size < 20e6 and weights_bytes(model) < 20e6
    for key in ('command', 'seed', 'train', 'network', 'dataset', 'validation', 'step'):
        assert key in prov, key
    assert prov['dataset']['config']['carm']['lao_deg'] == 90.0
    # fine-tuned weights carry every earlier stage's command, data and validation down to the first stage
    stage, stages = prov, 1
    while stage.get('init_from'):
        stage = stage['init_from']
        for key in ('command', 'dataset_seed', 'dataset_samples', 'dataset_config', 'validation', 'step'):
            assert key in stage, key
        stages += 1
    assert stages == 4
    assert prov['dataset']['samples'] == 10000 and stage['dataset_samples'] == 18000
    # the last stage: the paper's random fields and the breathing prior (issue 40)
    assert prov['dataset']['config']['prior']['probability'] == 0.6


@pytest.fixture(scope='module')
def shipped_eval(tmp_path_factory):
    """``gwnav motion eval --frames 10`` of the shipped weights (default precision): (output folder, JSON)."""
    tmp_path = tmp_path_factory.mktemp('motion_eval')
    out = subprocess.run([sys.executable, '-m', 'guidewire_bringup.cli', 'motion', 'eval', '--frames', '10',
                          '--out', str(tmp_path), '--quiet', '--json'], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    return tmp_path, json.loads(out.stdout)


@pytest.mark.numerical
def test_shipped_model_accuracy_on_the_test_sequence(shipped_eval):
    tmp_path, res = shipped_eval
    assert res['precision'] == ('bf16' if native_bf16() else 'fp32')
    for key in ('tre_centerline_mm', 'tre_mesh_mm', 'tre_axis_mm', 'mean_displacement_mm', 'inference_ms'):
        assert key in res, key
    assert res['frames'] == 10
    tre = res['tre_centerline_mm']['mean']
    disp = res['mean_displacement_mm']['centerline']['mean']
    assert tre <= MAX_TRE_CENTERLINE_MM, f'centerline TRE {tre:.2f} mm (displacement {disp:.2f} mm)'
    assert tre <= MIN_CORRECTION_FRACTION * disp
    assert res['tre_mesh_mm']['mean'] <= MAX_TRE_CENTERLINE_MM + 0.3
    assert (tmp_path / 'motion_eval.png').stat().st_size > 20_000


@pytest.mark.numerical
@pytest.mark.skipif(not native_bf16(), reason='this CPU has no native bf16 convolutions')
def test_shipped_model_bf16_inference_moves_the_centerlines_like_float32(shipped_eval):
    """The bf16 path (the default here) against float32 on test frames: measured 0.03-0.05 mm mean and at most
    0.09 mm per point over 10 frames (models/README.md); rounding the input image to bf16 gave 0.08-0.30 mm."""
    seq_dir = shipped_eval[0] / 'testseq'
    _, arr = load_test_sequence(seq_dir)
    model, _ = load_model(DEFAULT_MODEL)
    fp32, bf16 = MotionPredictor(model, precision='fp32'), MotionPredictor(model, precision='bf16')
    rest = arr['centerlines_rest_mm']
    for i in (0, 27, 49):
        a = fp32.displace(fp32.predict(arr['images'][i]), rest)
        b = bf16.displace(bf16.predict(arr['images'][i]), rest)
        d = np.linalg.norm(a - b, axis=1)
        assert d.mean() < 0.1 and d.max() < 0.25, (i, d.mean(), d.max())


#: the shipped biplane weights on the same 10 frames (models/README.md): 1.24 mm, LR 0.39 mm; + margin. One view
#: measures LR 1.15 mm there (its rays run along LR): a biplane network that ignored its second view would fail
MAX_BIPLANE_TRE_MM = 1.45
MAX_BIPLANE_LR_MM = 0.6


@pytest.mark.numerical
def test_shipped_biplane_model_sees_the_motion_along_the_lateral_rays(tmp_path):
    from fluoro_motion.core.model_io import SHIPPED_BIPLANE_MODEL
    model, prov = load_model(SHIPPED_BIPLANE_MODEL)
    assert SHIPPED_BIPLANE_MODEL.stat().st_size < 20e6 and model.config.views == 2
    assert prov['dataset']['config']['carm_b']['lao_deg'] == 0.0 and prov['init_from']['views'] == 1
    out = subprocess.run([sys.executable, '-m', 'guidewire_bringup.cli', 'motion', 'eval', '--model',
                          str(SHIPPED_BIPLANE_MODEL), '--frames', '10', '--out', str(tmp_path), '--quiet', '--json'],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res['along_ray'] == 'keep' and res['frames'] == 10
    assert res['tre_centerline_mm']['mean'] <= MAX_BIPLANE_TRE_MM, res['tre_centerline_mm']
    assert res['tre_axis_mm']['LR'] <= MAX_BIPLANE_LR_MM, res['tre_axis_mm']
