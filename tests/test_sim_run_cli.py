"""``gwnav sim run --anatomy FILE.json`` (issue 35): reports the file, not ``ybif``, and the wire it chose."""
from __future__ import annotations

import json

import pytest

from guidewire_sim import cli
from guidewire_sim.core.anatomy.procedural import BifurcationParams, bifurcation_tree

pytestmark = pytest.mark.unit


@pytest.fixture
def titles(monkeypatch):
    """Capture the picture's title instead of rendering it (the renderer is tested elsewhere)."""
    import guidewire_sim.core.harness.render as render
    seen = []

    def fake_render(sim, tip_path, out, title=''):
        seen.append(title)
        out.write_bytes(b'')

    monkeypatch.setattr(render, 'render_run_png', fake_render)
    return seen


@pytest.mark.parametrize('diameter, wire', [(4.0, 'heart'), (7.0, 'liver')])
def test_run_on_a_file_reports_the_file_and_its_wire(tmp_path, capsys, titles, diameter, wire):
    path = tmp_path / f'my_tree_{diameter:.0f}mm.json'
    bifurcation_tree(BifurcationParams.straight(35.0), diameter, name='my-tree').save(path)
    out = tmp_path / 'run' / 'r.png'
    rc = cli.main(['sim', 'run', '--anatomy', str(path), '--rotation', '0', '--out', str(out), '--json'])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary['anatomy'] == str(path) and summary['anatomy_name'] == 'my-tree'
    assert summary['wire'] == wire and summary['wire_reason'] == f'root diameter {diameter:.2f} mm'
    assert json.loads(out.with_suffix('.json').read_text()) == summary
    assert titles and titles[0].startswith(path.name + ' -> T1') and f'{wire} wire' in titles[0]
    assert 'ybif' not in titles[0]


def test_run_on_a_named_scene_reports_its_name_and_wire(tmp_path, capsys, titles):
    rc = cli.main(['sim', 'run', '--anatomy', 'ybif', '--rotation', '0', '--out', str(tmp_path / 'y.png'),
                   '--json'])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert (summary['anatomy'], summary['wire']) == ('ybif', 'heart')
    assert titles[0].startswith('ybif -> T1')


def test_run_refuses_to_overwrite_the_anatomy_file(tmp_path, capsys, titles):
    path = tmp_path / 'tree.json'
    bifurcation_tree(BifurcationParams.straight(35.0), 4.0, name='t').save(path)
    before = path.read_text()
    rc = cli.main(['sim', 'run', '--anatomy', str(path), '--out', str(tmp_path / 'tree.png')])
    assert rc == 2 and 'over the anatomy file' in capsys.readouterr().err
    assert path.read_text() == before and not titles
