"""FBG evaluation on simulated runs: the continuous fibre curve against the simulator's frames, the chosen design
against the bar, and the ``gwnav fbg eval`` command."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fbg_shape.core import evaluation as ev

GWNAV = Path(sys.prefix) / 'bin' / 'gwnav'
TOL = {
    'floor_tangent_deg': 1e-6,     # the fibre curve reproduces the simulator's last edge exactly
    'dense_vs_curve_mm': 0.05,     # 0.25 mm gratings, no noise: the reconstruction converges to the fibre curve
    'design_vs_curve_mm': 0.1,     # the chosen design at 1 pm in the Y bifurcation
    'design_tangent_deg': 0.5,
    'preset_vs_curve_mm': 0.3,     # fbg-array (mechanics) and ofdr in the Y bifurcation (measured 0.22, 0.045)
}


@pytest.fixture(scope='module')
def ybif_samples():
    return ev.collect_samples(ev.RunConfig(scenes=('ybif',), max_steps=160, sample_every=40, seed=1))


@pytest.mark.numerical
def test_floor_reproduces_the_simulators_tip_tangent(ybif_samples):
    floor = ev.evaluate_floor(ybif_samples)['all']
    assert floor['tangent_error_deg']['n'] == len(ybif_samples) >= 6
    assert floor['tangent_error_deg']['max'] < TOL['floor_tangent_deg']
    # the continuous curve and the node polyline differ only by the discretisation (fine 0.75 mm tip here)
    assert floor['tip_error_mm']['max'] < 0.1
    assert 5.0 < floor['max_node_turn_deg']['max'] < 90.0      # the J tip turns ~16 deg per 0.75 mm node


@pytest.mark.numerical
def test_dense_noise_free_gratings_converge_to_the_fibre_curve(ybif_samples):
    dense = ev.FibreDesign(noise_pm=0.0, distal_spacing_mm=0.25, proximal_spacing_mm=0.25, grating_length_mm=0.25)
    coarse = ev.FibreDesign(noise_pm=0.0, distal_spacing_mm=5.0, proximal_spacing_mm=5.0)
    res = ev.evaluate_designs(ybif_samples, [dense, coarse])
    d, c = res[0]['summary']['all'], res[1]['summary']['all']
    assert d['tip_error_vs_curve_mm']['max'] < TOL['dense_vs_curve_mm']
    assert c['tip_error_vs_curve_mm']['max'] > 5 * d['tip_error_vs_curve_mm']['max']   # spacing matters


@pytest.mark.numerical
def test_chosen_design_in_the_y_bifurcation(ybif_samples):
    res = ev.evaluate_designs(ybif_samples, [ev.FibreDesign(noise_pm=1.0)], keep_rows=True)[0]
    a = res['summary']['all']
    assert a['tip_error_vs_curve_mm']['max'] < TOL['design_vs_curve_mm']
    assert a['tangent_error_deg']['max'] < TOL['design_tangent_deg']
    assert res['dropped_gratings'] == 0
    assert all(len(r['node_errors_mm']) == len(r['node_arc_mm']) for r in res['rows'])


@pytest.mark.slow
def test_chosen_design_meets_the_bar_in_heart_and_liver():
    """The issue's bar at 1 pm over oracle runs in the moving heart and liver trees (1-2 minutes): against the
    curve the fibre sampled, and against the simulator's nodes wherever the polyline resolves the wire."""
    samples = ev.collect_samples(ev.RunConfig())
    res = ev.evaluate_designs(samples, [ev.FibreDesign(noise_pm=ev.BAR_NOISE_PM)])[0]
    check = ev.bar_check(res)
    assert check['pass_vs_curve'] and check['pass_resolved'], res['summary']['all']
    assert res["resolved_states"] >= 0.5 * len(samples)      # not a vacuous pass


@pytest.mark.slow
def test_sensor_presets_over_heart_and_liver_runs():
    """Issue 41 over the oracle runs in the moving heart and liver (about a minute): distributed sensing meets its
    bar (tip max <= 0.5 mm); on the 5 mm array the mechanics halves the interpolation's mean tip error."""
    samples = ev.collect_samples(ev.RunConfig())
    designs = [ev.FibreDesign(sensor='ofdr', distal_spacing_mm=None, reconstruction='mechanics')] + [
        ev.FibreDesign(sensor='fbg-array', distal_spacing_mm=5.0, reconstruction=m)
        for m in ('interpolation', 'mechanics')]
    ofdr, interp, mech = (r['summary']['all']['tip_error_mm'] for r in ev.evaluate_designs(samples, designs))
    assert ofdr['max'] <= ev.SENSOR_BARS['ofdr']['limits'][('tip_error_mm', 'max')], ofdr
    assert mech['mean'] < 0.6 * interp['mean'], (mech, interp)


def _gwnav(*args):
    return subprocess.run([str(GWNAV), 'fbg', *args], capture_output=True, text=True, timeout=300)


@pytest.mark.numerical
def test_sensor_presets_in_the_y_bifurcation(ybif_samples):
    """Both sensors with the 'mechanics' reconstruction stay near the fibre curve in the Y bifurcation; the plain
    interpolation of the 5 mm array misses the J tip between its gratings."""
    designs = [ev.FibreDesign(sensor='fbg-array', distal_spacing_mm=5.0, reconstruction=m)
               for m in ('interpolation', 'mechanics')] + [ev.FibreDesign(sensor='ofdr', distal_spacing_mm=None,
                                                                           reconstruction='mechanics')]
    res = ev.evaluate_designs(ybif_samples, designs)
    interp, mech, ofdr = (r['summary']['all'] for r in res)
    assert mech['tip_error_vs_curve_mm']['max'] < TOL['preset_vs_curve_mm']
    assert ofdr['tip_error_vs_curve_mm']['max'] < TOL['preset_vs_curve_mm']
    assert interp['tip_error_vs_curve_mm']['max'] > 1.5 * mech['tip_error_vs_curve_mm']['max']   # 0.47 mm
    assert res[1]['reconstruct_ms']['n'] == len(ybif_samples)
    check = ev.sensor_bar_check(res[1])
    assert check is not None and check['sensor'] == 'fbg-array' and len(check['checks']) == 4
    assert ev.sensor_bar_check(ev.evaluate_designs(ybif_samples[:1], [ev.FibreDesign(
        sensor='fbg-array', distal_spacing_mm=10.0)])[0]) is None          # not the bar's design


@pytest.mark.unit
def test_cli_eval_prints_one_json_object_and_writes_pngs(tmp_path):
    proc = _gwnav('eval', '--scenes', 'ybif', '--max-steps', '60', '--sample-every', '30', '--noise-pm', '0,1',
                  '--spacing-mm', '3,5', '--gauge-mm', '0.65', '--noise-ue', '2', '--policy-episodes', '0',
                  '--json', '--no-progress', '--out', str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout)
    for key in ('tip_error_mm', 'tangent_error_deg', 'rms_shape_error_mm', 'bar', 'bars', 'table', 'floor', 'png',
                'reconstruct_ms', 'profiles'):
        assert key in res
    # fbg: spacings x noise x (interpolation, mechanics, mechanics+lumen); ofdr: 1 x 1 x 2 (no lumen: dense)
    assert len(res['table']) == 2 * 2 * 3 + 1 * 1 * 2
    head = res['headline_design']
    assert (head['sensor'], head['distal_spacing_mm'], head['noise'], head['reconstruction']) == (
        'fbg-array', 5.0, 1.0, 'mechanics')
    assert {(b['sensor'], b['reconstruction']) for b in res['bars']} == {
        ('fbg-array', 'interpolation'), ('fbg-array', 'mechanics'), ('fbg-array', 'mechanics+lumen'),
        ('ofdr', 'interpolation'), ('ofdr', 'mechanics')}
    lumen = [r for r in res['table'] if r['design']['lumen'] == 'truth']
    assert lumen and all(r['design']['reconstruction'] == 'mechanics+lumen' for r in lumen)
    for png in res['png']:
        assert Path(png).stat().st_size > 10_000
    assert json.loads((tmp_path / 'fbg_eval.json').read_text())['samples'] == res['samples']


@pytest.mark.unit
@pytest.mark.parametrize('args', [['--noise-pm', 'one'], ['--spacing-mm', '0'], ['--scenes', 'brain'],
                                  ['--twist-coupling', '2'], ['--episodes', '0'],
                                  ['--sensor', 'graded', '--dense-length-mm', '400'], ['--sensor', 'luna'],
                                  ['--reconstruction', 'spline'], ['--gauge-mm', '-1'], ['--spacing-mm', '1'],
                                  ['--policy-episodes', '-1'], ['--lumen', 'maybe']])
def test_cli_bad_input_is_one_line_and_exit_2(args):
    proc = _gwnav('eval', *args)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if not ln.startswith('gwnav: warning: ')]
    assert len(lines) == 1 and lines[0].startswith('gwnav: error: '), proc.stderr
    assert proc.stdout == ''


@pytest.mark.unit
def test_summaries_ignore_undefined_values():
    s = ev.summarize([1.0, float('nan'), 3.0])
    assert s['n'] == 2 and s['mean'] == 2.0 and s['max'] == 3.0
    assert np.isnan(ev.summarize([float('nan')])['mean'])
