"""The ROS-free core wall: every module under ros_ws/src/<pkg>/<pkg>/core/ imports without rclpy or any
ROS message package, and no core file imports them textually."""
import ast
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / 'ros_ws' / 'src'
CORE_DIRS = sorted(d for d in SRC.glob('*/*/core') if (d / '__init__.py').exists())
FORBIDDEN_ROOT = re.compile(r'^(rclpy|rosidl\w*|rmw\w*|rcl\w*|\w+_msgs|\w+_srvs|\w+_interfaces)$')

# Runs in a fresh interpreter: rclpy is poisoned (sys.modules['rclpy'] = None makes `import rclpy` fail) and a
# meta-path finder refuses every other ROS message / middleware package, then each module is imported.
IMPORTER = r'''
import importlib, importlib.abc, json, re, sys, traceback
sys.modules['rclpy'] = None
FORBIDDEN = re.compile(sys.argv[1])
class Wall(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if FORBIDDEN.match(name.split('.')[0]):
            raise ImportError(f'core must not import {name!r} (ROS-free core)')
        return None
sys.meta_path.insert(0, Wall())
errors = {}
for mod in sys.argv[2:]:
    try:
        importlib.import_module(mod)
    except BaseException:
        errors[mod] = traceback.format_exc(limit=-3)
leaked = sorted(m for m in sys.modules if sys.modules[m] is not None and FORBIDDEN.match(m.split('.')[0]))
print(json.dumps({'errors': errors, 'leaked': leaked}))
'''


def core_modules(core_dir: Path) -> list[str]:
    pkg_root = core_dir.parent.parent   # ros_ws/src/<pkg>
    mods = []
    for path in sorted(core_dir.rglob('*.py')):
        parts = list(path.relative_to(pkg_root).with_suffix('').parts)
        if parts[-1] == '__init__':
            parts.pop()
        mods.append('.'.join(parts))
    return mods


def test_every_package_has_a_core():
    names = {d.parent.name for d in CORE_DIRS}
    packages = {p.parent.name for p in SRC.glob('*/package.xml')}
    assert packages and packages <= names, f'packages without <pkg>/core/__init__.py: {sorted(packages - names)}'


@pytest.mark.parametrize('core_dir', CORE_DIRS, ids=[d.parent.name for d in CORE_DIRS])
def test_core_imports_without_ros(core_dir):
    mods = core_modules(core_dir)
    proc = subprocess.run([sys.executable, '-c', IMPORTER, FORBIDDEN_ROOT.pattern, *mods],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-4000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert not result['errors'], '\n'.join(f'--- {m}\n{tb}' for m, tb in result['errors'].items())
    assert not result['leaked'], f'ROS modules loaded by core: {result["leaked"]}'


def forbidden_imports(path: Path) -> list[str]:
    text = path.read_text()
    try:
        tree = ast.parse(text, str(path))
    except SyntaxError:   # reported by the import test; fall back to a textual scan here
        return [f'{path.name}: {line.strip()}' for line in text.splitlines()
                if re.match(r'\s*(import|from)\s+(rclpy|\w+_msgs)\b', line)]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif (isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)
              and getattr(node.func, 'attr', getattr(node.func, 'id', None)) in ('import_module', '__import__')):
            names = [node.args[0].value]
        else:
            continue
        where = f'{path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}:{node.lineno}'
        found += [f'{where}: {n}' for n in names if FORBIDDEN_ROOT.match(n.split('.')[0])]
    return found


@pytest.mark.parametrize('core_dir', CORE_DIRS, ids=[d.parent.name for d in CORE_DIRS])
def test_core_has_no_ros_imports_in_source(core_dir):
    found = [hit for path in sorted(core_dir.rglob('*.py')) for hit in forbidden_imports(path)]
    assert not found, 'ROS imports in core:\n' + '\n'.join(found)


@pytest.mark.parametrize('line', ['import rclpy', 'from std_msgs.msg import String', 'import sensor_msgs.msg'])
def test_the_wall_catches_ros_imports(tmp_path, line):
    pkg = tmp_path / 'walltest' / 'core'
    pkg.mkdir(parents=True)
    (tmp_path / 'walltest' / '__init__.py').write_text('')
    (pkg / '__init__.py').write_text('')
    (pkg / 'bad.py').write_text(f'def f():\n    {line}\n\n\n{line}\n')
    mods = ['walltest.core', 'walltest.core.bad']
    proc = subprocess.run([sys.executable, '-c', IMPORTER, FORBIDDEN_ROOT.pattern, *mods],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert list(result['errors']) == ['walltest.core.bad']
    assert line.split()[1].split('.')[0] in result['errors']['walltest.core.bad']
    assert len(forbidden_imports(pkg / 'bad.py')) == 2
