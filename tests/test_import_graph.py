"""The workspace's module import graph, built from the source (AST, no import): no cycles, and no core/ or ros/
module imports a CLI module (``cli.py``, ``*_cli.py``).

Every ``import`` and ``from ... import`` counts, also those inside functions (a lazy import that closes a cycle
is still a cycle: the two modules cannot be understood or tested one without the other). An import of
``a.b.c`` is an edge to the module ``a.b.c`` only (not to the packages ``a`` and ``a.b`` it also initialises);
``from a.b import c`` is an edge to ``a.b.c`` when that is a module, else to ``a.b``.

    .venv/bin/python tests/test_import_graph.py [ROOT]     # prints the cycles and CLI imports of a checkout
"""
from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: the workspace packages: ros_ws/src/<name>/<name>/
PACKAGES = ('guidewire_common', 'guidewire_sim', 'fluoro_motion', 'nav_policy', 'fbg_shape', 'guidewire_bringup')


def package_modules(root: Path = ROOT) -> dict[str, Path]:
    """Module name -> file of every module of the workspace packages (a package is its ``__init__``)."""
    mods = {}
    for pkg in PACKAGES:
        base = root / 'ros_ws' / 'src' / pkg
        for path in sorted((base / pkg).rglob('*.py')):
            parts = list(path.relative_to(base).with_suffix('').parts)
            if parts[-1] == '__init__':
                parts.pop()
            mods['.'.join(parts)] = path
    return mods


def imported_modules(module: str, path: Path, modules) -> dict[str, int]:
    """Workspace module -> line of each one ``path`` (the module ``module``) imports: ``import a.b`` gives
    ``a.b``; ``from a.b import c`` gives ``a.b.c`` when that is a module, else ``a.b``."""
    tree = ast.parse(path.read_text(), str(path))
    here = module.split('.') if path.name == '__init__.py' else module.split('.')[:-1]
    found: dict[str, int] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[:len(here) - (node.level - 1)]
                prefix = '.'.join(base + ([node.module] if node.module else []))
            else:
                prefix = node.module or ''
            targets = [f'{prefix}.{a.name}' if f'{prefix}.{a.name}' in modules else prefix for a in node.names]
        else:
            continue
        for t in targets:
            if t in modules and t != module:
                found.setdefault(t, node.lineno)
    return found


def import_graph(root: Path = ROOT) -> dict[str, dict[str, int]]:
    """module -> {imported workspace module: line} for every workspace module."""
    mods = package_modules(root)
    return {m: imported_modules(m, p, mods) for m, p in mods.items()}


def cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The import cycles: strongly connected components of more than one module (Tarjan), each sorted."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(max(10_000, sys.getrecursionlimit()))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def is_cli(module: str) -> bool:
    last = module.rsplit('.', 1)[-1]
    return last == 'cli' or last.endswith('_cli')


def is_core_or_ros(module: str) -> bool:
    return bool({'core', 'ros'} & set(module.split('.')[1:]))


def cli_imports(graph: dict[str, dict[str, int]]) -> list[str]:
    """'module:line -> cli module' for every core/ or ros/ module importing a CLI module."""
    return sorted(f'{m}:{line} -> {t}' for m, edges in graph.items() if is_core_or_ros(m)
                  for t, line in edges.items() if is_cli(t))


#: core/ or ros/ modules that still import a CLI module, each waiting for a change by the owner of the file:
#: the entry must name a real import (the test fails once it is gone, so that the entry goes too)
PENDING_CLI_IMPORTS: set[str] = set()


@pytest.fixture(scope='module')
def graph():
    return import_graph(ROOT)


def test_the_graph_sees_the_workspace(graph):
    assert {m.split('.')[0] for m in graph} == set(PACKAGES)
    assert 'nav_policy.core.driver' in graph['nav_policy.core.env']
    assert 'guidewire_sim.core.episode' in graph['nav_policy.core.env']      # across packages


def test_no_import_cycles(graph):
    found = cycles(graph)
    assert not found, 'import cycles:\n' + '\n'.join(
        ' <-> '.join(c) + '\n    ' + '; '.join(f'{a} -> {b} (line {graph[a][b]})' for a in c for b in graph[a]
                                                 if b in c) for c in found)


def test_no_core_or_ros_module_imports_a_cli_module(graph):
    found = cli_imports(graph)
    pending = {f.split(':')[0] + ' -> ' + f.split(' -> ')[1] for f in found} & PENDING_CLI_IMPORTS
    bad = [f for f in found if f.split(':')[0] + ' -> ' + f.split(' -> ')[1] not in pending]
    assert not bad, ('core/ros modules importing CLI modules (take what they need from the core modules the CLI '
                     'takes it from, e.g. nav_policy.core.policies: DEFAULT_POLICY, load_policy; '
                     'nav_policy.core.rollout: run_policy_episode):\n' + '\n'.join(bad))
    assert pending == PENDING_CLI_IMPORTS, f'no longer pending (remove): {sorted(PENDING_CLI_IMPORTS - pending)}'


@pytest.mark.parametrize('files, want', [
    ({'a/core/x.py': 'from . import y\n', 'a/core/y.py': 'def f():\n    from .x import g\n'},
     ['a.core.x', 'a.core.y']),
    ({'a/core/x.py': 'from a.cli import main\n', 'a/cli.py': ''}, 'a.core.x:1 -> a.cli'),
    ({'a/ros/n.py': 'import a.tools_cli\n', 'a/tools_cli.py': ''}, 'a.ros.n:1 -> a.tools_cli'),
])
def test_the_checks_catch_cycles_and_cli_imports(tmp_path, monkeypatch, files, want):
    monkeypatch.setattr(sys.modules[__name__], 'PACKAGES', ('a',))
    for rel, text in {'a/__init__.py': '', 'a/core/__init__.py': '', 'a/ros/__init__.py': '', **files}.items():
        p = tmp_path / 'ros_ws' / 'src' / 'a' / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    g = import_graph(tmp_path)
    try:
        if isinstance(want, list):
            assert cycles(g) == [want]
        else:
            assert cli_imports(g) == [want] and not cycles(g)
    finally:
        import_graph(ROOT)


if __name__ == '__main__':
    g = import_graph(Path(sys.argv[1]).resolve() if len(sys.argv) > 1 else ROOT)
    for c in cycles(g):
        print('cycle:', ' <-> '.join(c))
    for f in cli_imports(g):
        print('cli import:', f)


def test_gwnav_help_imports_neither_torch_nor_stable_baselines():
    """``gwnav --help`` builds every group's parser: that must not wait for the heavy libraries (it took 4.7 s
    when the motion network's training module and the CT trees were imported for defaults and names; 0.9 s now)."""
    import subprocess
    code = ('import sys; from guidewire_bringup import cli; cli.build_parser(); '
            'print(sorted(m for m in ("torch", "stable_baselines3") if m in sys.modules))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == '[]', out.stdout + out.stderr
