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
PACKAGES = ('guidewire_common', 'guidewire_sim', 'fluoro_motion', 'nav_policy', 'fbg_shape', 'guidewire_bringup')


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


def package_cycles(src: Path = SRC, packages=PACKAGES) -> list[list[str]]:
    """Cycles of the packages' ``<exec_depend>`` graph (colcon refuses to build a workspace with one)."""
    graph = {p: sorted(declared(src / p / 'package.xml')['exec'] & set(packages) - {p}) for p in packages}
    cycles, state = [], {}

    def visit(node, stack):
        state[node] = 'open'
        for nxt in graph[node]:
            if state.get(nxt) == 'open':
                ring = stack[stack.index(nxt):]
                k = ring.index(min(ring))            # one spelling per cycle: from its smallest name
                cycles.append(ring[k:] + ring[:k] + [ring[k]])
            elif nxt not in state:
                visit(nxt, stack + [nxt])
        state[node] = 'done'
    for p in packages:
        if p not in state:
            visit(p, [p])
    return cycles


#: the one package cycle left: fbg_shape's evaluation harness (``gwnav fbg eval``) runs the shipped policy for
#: wire states, while nav_policy's FBG shape source reconstructs with fbg_shape. The entry must name a real cycle
#: (the test fails once it is gone, so that the entry goes too).
PENDING_CYCLES = [['fbg_shape', 'nav_policy', 'fbg_shape']]


def test_package_dependencies_have_no_cycle():
    found = package_cycles()
    assert [c for c in found if c not in PENDING_CYCLES] == [], f'package dependency cycles: {found}'
    assert all(c in found for c in PENDING_CYCLES), 'a pending cycle is gone: remove it from PENDING_CYCLES'
    deps = declared(SRC / 'guidewire_common' / 'package.xml')['exec']
    assert not deps & set(PACKAGES), 'guidewire_common must depend on no other workspace package'


def test_the_cycle_check_finds_a_cycle(tmp_path):
    for name, dep in (('a', 'b'), ('b', 'c'), ('c', 'a'), ('d', 'a')):
        (tmp_path / name).mkdir()
        (tmp_path / name / 'package.xml').write_text(f'<package format="3"><name>{name}</name>'
                                                     f'<exec_depend>{dep}</exec_depend></package>')
    assert package_cycles(tmp_path, ('a', 'b', 'c', 'd')) == [['a', 'b', 'c', 'a']]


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
