"""Every import of a workspace package from inside another is declared in the importer's package.xml: as an
``<exec_depend>`` for the package's own modules, as an ``<exec_depend>`` or ``<test_depend>`` for its tests.

Imports are read from the source (AST), also those inside functions: a lazy import still needs the package
installed when the code runs.
"""
from __future__ import annotations

import ast
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / 'ros_ws' / 'src'
PACKAGES = ('guidewire_sim', 'fluoro_motion', 'nav_policy', 'fbg_shape', 'guidewire_bringup')


def declared(package_xml: Path) -> dict[str, set[str]]:
    """{'exec': exec_depends, 'test': test_depends} of a package.xml (``<depend>`` counts as both)."""
    root = ET.parse(package_xml).getroot()
    both = {e.text.strip() for e in root.iter('depend')}
    return {'exec': both | {e.text.strip() for e in root.iter('exec_depend')},
            'test': both | {e.text.strip() for e in root.iter('test_depend')}}


def workspace_imports(path: Path, packages=PACKAGES) -> dict[str, int]:
    """Workspace package -> first line at which ``path`` imports it (absolute imports only)."""
    found: dict[str, int] = {}
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        for n in names:
            top = n.split('.')[0]
            if top in packages:
                found.setdefault(top, node.lineno)
    return found


def undeclared(src: Path = SRC, packages=PACKAGES) -> list[str]:
    """'importer file:line imports PKG (not a KIND depend)' for every undeclared import."""
    bad = []
    for pkg in packages:
        deps = declared(src / pkg / 'package.xml')
        for path in sorted((src / pkg).rglob('*.py')):
            rel = path.relative_to(src / pkg)
            kind = 'test' if rel.parts[0] == 'test' else 'exec'
            allowed = deps['exec'] | (deps['test'] if kind == 'test' else set())
            for other, line in workspace_imports(path, packages).items():
                if other != pkg and other not in allowed:
                    bad.append(f'{pkg}/{rel}:{line} imports {other} (not an <{kind}_depend> of {pkg})')
    return bad


def test_every_workspace_package_has_a_package_xml():
    assert all((SRC / p / 'package.xml').is_file() for p in PACKAGES)


def test_imports_of_workspace_packages_are_declared():
    bad = undeclared()
    assert not bad, 'undeclared dependencies (add them to package.xml):\n' + '\n'.join(bad)


@pytest.mark.parametrize('code, depends, want', [
    ('import b.core\n', '', ['a/a/m.py:1 imports b (not an <exec_depend> of a)']),
    ('def f():\n    from b.core import x\n', '', ['a/a/m.py:2 imports b (not an <exec_depend> of a)']),
    ('import b\n', '<exec_depend>b</exec_depend>', []),
    ('import b\n', '<depend>b</depend>', []),
    ('import b\n', '<test_depend>b</test_depend>', ['a/a/m.py:1 imports b (not an <exec_depend> of a)']),
    ('from . import m\nimport numpy\n', '', []),
])
def test_the_check_catches_undeclared_imports(tmp_path, code, depends, want):
    for name in ('a', 'b'):
        (tmp_path / name / name).mkdir(parents=True)
        (tmp_path / name / name / '__init__.py').write_text('')
    (tmp_path / 'a' / 'package.xml').write_text(f'<package format="3"><name>a</name>{depends}</package>')
    (tmp_path / 'b' / 'package.xml').write_text('<package format="3"><name>b</name></package>')
    (tmp_path / 'a' / 'a' / 'm.py').write_text(code)
    assert undeclared(tmp_path, ('a', 'b')) == want
