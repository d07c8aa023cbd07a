"""``gwnav fbg bench``: the reconstruction timed per state, the lumen's work counted, bad arguments refused."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from fbg_shape.core import evaluation as ev
from fbg_shape.core.bench import BENCH_DESIGNS, BenchConfig, pin_to_cpu, time_design

GWNAV = Path(sys.prefix) / 'bin' / 'gwnav'


@pytest.fixture(scope='module')
def samples():
    return ev.collect_samples(ev.RunConfig(scenes=('ybif',), max_steps=120, sample_every=40, seed=1))


@pytest.mark.unit
def test_time_design_summarises_every_state(samples):
    lumen = next(d for d in BENCH_DESIGNS if d.lumen)
    res = time_design(samples, lumen, BenchConfig(repeats=2, cpu=None))
    assert res['states'] == len(samples) >= 2 and res['repeats'] == 2
    ms = res['reconstruct_ms']
    assert 0.0 < ms['p50'] <= ms['p95'] <= ms['max'] < 1000.0 and ms['n'] == len(samples)
    assert 0 <= res['lumen']['refined_states'] <= len(samples)
    assert res['bar']['pass'] == (ms['p50'] <= res['bar']['limit_ms'])
    assert 'lumen' not in time_design(samples[:1], BENCH_DESIGNS[0], BenchConfig(repeats=1, cpu=None))


@pytest.mark.unit
def test_bench_config_and_cpu_errors():
    with pytest.raises(ValueError, match='repeats'):
        BenchConfig(repeats=0)
    with pytest.raises(ValueError, match='cpu'):
        BenchConfig(cpu=-2)
    with pytest.raises(ValueError, match='not available'):
        pin_to_cpu(10_000)
    assert pin_to_cpu(None) is None
    with pytest.raises(ValueError, match='no wire states'):
        time_design([], BENCH_DESIGNS[0])


@pytest.mark.unit
def test_cli_bench_prints_one_json_object():
    proc = subprocess.run([str(GWNAV), 'fbg', 'bench', '--scenes', 'ybif', '--max-steps', '80', '--sample-every',
                           '40', '--repeats', '1', '--cpu', '-1', '--json', '--no-progress'],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout)
    assert res['cpu'] is None and res['states'] >= 1 and len(res['results']) == len(BENCH_DESIGNS)
    assert [r['design']['reconstruction'] for r in res['results']] == [
        'interpolation', 'mechanics', 'mechanics+lumen', 'mechanics']
