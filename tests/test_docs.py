"""The user documentation (issue 35): sizes, links, no ``../shared`` references, the ``gwnav`` commands it names.

- README.md <= 10 KB; every package README (``ros_ws/src/*/README.md``) and model card
  (``ros_ws/src/*/*/models/README.md``) <= 8 KB.
- Every relative link and image of every documentation file resolves to a file or folder in the repository.
- No documentation file points at ``../shared`` (a clone does not have it).
- Every ``gwnav GROUP [COMMAND]`` the README names exists in the help of ``gwnav`` and of its group.
- No ``TODO(...)`` marker is left.
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / 'README.md'
README_MAX_BYTES = 10 * 1024
PACKAGE_README_MAX_BYTES = 8 * 1024


def _rel(p: Path) -> str:
    return p.relative_to(ROOT).as_posix()


def package_readmes() -> list[Path]:
    return sorted(ROOT.glob('ros_ws/src/*/README.md')) + sorted(ROOT.glob('ros_ws/src/*/*/models/README.md'))


def doc_files() -> list[Path]:
    files = [README, ROOT / 'CHANGELOG.md', ROOT / 'docker' / 'README.md']
    files += sorted((ROOT / 'docs').rglob('*.md')) + package_readmes()
    return [f for f in files if f.is_file()]


_FENCE = re.compile(r'^(```|~~~).*?^\1', re.S | re.M)
_LINK = re.compile(r'!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+"[^"]*")?\s*\)')


def links(text: str) -> list[str]:
    """Targets of inline Markdown links and images outside fenced code blocks."""
    return _LINK.findall(_FENCE.sub('', text))


def test_readme_size():
    assert README.stat().st_size <= README_MAX_BYTES, f'README.md is {README.stat().st_size} bytes'


@pytest.mark.parametrize('path', package_readmes(), ids=_rel)
def test_package_readme_size(path):
    size = path.stat().st_size
    assert size <= PACKAGE_README_MAX_BYTES, f'{_rel(path)} is {size} bytes (> {PACKAGE_README_MAX_BYTES})'


def test_every_package_has_a_readme():
    for pkg in sorted((ROOT / 'ros_ws' / 'src').iterdir()):
        if (pkg / 'package.xml').is_file():
            assert (pkg / 'README.md').is_file(), f'{pkg.name} has no README.md'


def test_docker_readme_exists_where_the_dockerfile_says():
    dockerfile = (ROOT / 'docker' / 'Dockerfile').read_text()
    assert 'docker/README.md' in dockerfile
    text = (ROOT / 'docker' / 'README.md').read_text()
    for needed in ('docker build', '--shm-size', 'scripts/test.sh', 'run_graph.sh', '--network'):
        assert needed in text, f'docker/README.md does not mention {needed}'


@pytest.mark.parametrize('path', doc_files(), ids=_rel)
def test_relative_links_resolve(path):
    missing = []
    for target in links(path.read_text()):
        if re.match(r'^[a-z][a-z0-9+.-]*:', target) or target.startswith('#'):
            continue   # http(s), mailto, in-page anchors
        dest = (path.parent / target.split('#', 1)[0]).resolve()
        if not dest.is_relative_to(ROOT) or not dest.exists():
            missing.append(target)
    assert not missing, f'{_rel(path)}: links that do not resolve inside the repository: {missing}'


@pytest.mark.parametrize('path', doc_files(), ids=_rel)
def test_no_reference_to_shared(path):
    text = path.read_text()
    assert '../shared' not in text, f'{_rel(path)} points at ../shared, which a clone does not have'


def test_link_parser():
    text = 'a [x](docs/a.md) ![p](img/b.png "t") [web](https://e.org) [in](#s)\n```\n[no](c.md)\n```\n'
    assert links(text) == ['docs/a.md', 'img/b.png', 'https://e.org', '#s']


# ------------------------------------------------------------------------------------------- gwnav commands
_CODE = re.compile(r'```.*?```|`[^`\n]+`', re.S)
_GWNAV = re.compile(r'(?<![\w.-])gwnav((?:\s+[a-z][a-z0-9-]*)*)')


def gwnav_commands(text: str) -> set[tuple[str, str | None]]:
    """``(group, command or None)`` of every ``gwnav ...`` in the code of ``text``. In ``gwnav G A`` / ``B`` /
    ``gwnav G C`` tables each is written out; the words after the group are its command (the first word only)."""
    found = set()
    for code in _CODE.findall(text):
        for m in _GWNAV.finditer(code):
            words = m.group(1).split()
            if words:
                found.add((words[0], words[1] if len(words) > 1 else None))
    return found


def test_gwnav_command_parser():
    text = '`gwnav sim run --anatomy x` and `gwnav viz` and\n```bash\n.venv/bin/gwnav policy eval --json\n```\n`gwnav`'
    assert gwnav_commands(text) == {('sim', 'run'), ('viz', None), ('policy', 'eval')}


@pytest.fixture(scope='module')
def gwnav_parser():
    from guidewire_bringup.cli import build_parser
    return build_parser()


def _choices(parser) -> dict:
    import argparse
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


@pytest.mark.parametrize('group, command', sorted(gwnav_commands(README.read_text()), key=str))
def test_readme_gwnav_commands_exist(gwnav_parser, group, command):
    groups = _choices(gwnav_parser)
    assert group in groups and group in gwnav_parser.format_help(), f'no group `gwnav {group}` in gwnav --help'
    if command is None:
        return
    group_parser = groups[group]
    commands = _choices(group_parser)
    assert command in commands and command in group_parser.format_help(), (
        f'no command `gwnav {group} {command}` in `gwnav {group} --help` (has {sorted(commands)})')


# ------------------------------------------------------------------------------------------- pending figures
@pytest.mark.parametrize('path', doc_files(), ids=_rel)
def test_no_todo_left(path):
    todos = [line.strip() for line in path.read_text().splitlines() if 'TODO(' in line]
    assert not todos, f'{_rel(path)}: {len(todos)} TODO markers left: {todos}'
