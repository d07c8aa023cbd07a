"""The `gwnav` command: a dispatcher over command groups contributed by the workspace packages.

A package contributes a group through the entry-point group ``gwnav.groups`` in its setup.py::

    entry_points={'gwnav.groups': ['sim = guidewire_sim.cli:register_sim']}

``register_sim(subparsers)`` receives the top-level ``argparse`` subparsers action, adds its group parser
(``subparsers.add_parser('sim', help=...)``) with its own subcommands, and sets ``func`` on every leaf parser
(``leaf.set_defaults(func=run_bench)``). ``func(args)`` returns the exit code (``None`` counts as 0).
Keep ``register`` cheap (argparse only): heavy imports belong inside ``func`` so that ``gwnav --help`` stays fast.

Conventions (ARCHITECTURE.md, "The gwnav command"): ``--help`` on every level, ``--json`` prints one JSON
object on stdout, exit code 0 on success and 2 on bad input with a one-line error ``gwnav: error: ...``.
Parsers created below this dispatcher (the group parsers and their subparsers) are ``GwnavParser``
instances, so argparse usage errors already follow that convention.

A group whose import or registration fails is skipped with a one-line warning on stderr; the other groups
keep working. This module does not import rclpy or any package's code besides the entry points.
"""
from __future__ import annotations

import argparse
import sys
from importlib import metadata
from typing import Any, Iterable, Sequence

ENTRY_POINT_GROUP = 'gwnav.groups'
EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2


class GwnavParser(argparse.ArgumentParser):
    """ArgumentParser with a one-line usage error and help-on-missing-subcommand support."""

    def error(self, message: str) -> None:  # noqa: D401 - argparse API
        self.exit(EXIT_USAGE, f"gwnav: error: {message} (see '{self.prog} --help')\n")

    def add_subparsers(self, **kwargs: Any) -> argparse._SubParsersAction:
        # Remember the deepest parser that has subcommands: when the user stops there (`gwnav sim`),
        # main() prints that parser's help and exits 2. Subparser defaults override their parents'.
        kwargs.setdefault('metavar', 'COMMAND')
        action = super().add_subparsers(**kwargs)
        self.set_defaults(_gwnav_parser=self)
        return action


def _version() -> str:
    try:
        return metadata.version('guidewire_bringup')
    except metadata.PackageNotFoundError:
        return 'unknown'


def discover_groups() -> list[Any]:
    """Entry points of the ``gwnav.groups`` group, deduplicated and sorted by name."""
    seen: dict[tuple[str, str], Any] = {}
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        seen.setdefault((ep.name, ep.value), ep)
    return sorted(seen.values(), key=lambda ep: ep.name)


def _warn(message: str) -> None:
    print(f'gwnav: warning: {message}', file=sys.stderr)


def build_parser(groups: Iterable[Any] | None = None) -> GwnavParser:
    """The full parser. ``groups``: objects with ``.name`` and ``.load()`` (entry points); default: discovered."""
    parser = GwnavParser(
        prog='gwnav',
        description='Offline tools of the guidewire navigation workspace. Run `gwnav GROUP --help` for a group.',
    )
    parser.add_argument('--version', action='version', version=f'gwnav {_version()}')
    subparsers = parser.add_subparsers(title='command groups', dest='_gwnav_group')
    for ep in discover_groups() if groups is None else groups:
        name = getattr(ep, 'name', '?')
        try:
            register = ep.load()
        except Exception as exc:  # noqa: BLE001 - one broken package must not break the others
            _warn(f"command group '{name}' unavailable: cannot load {getattr(ep, 'value', '?')}: "
                  f'{type(exc).__name__}: {_one_line(exc)}')
            continue
        before = dict(subparsers.choices)
        try:
            register(subparsers)
        except Exception as exc:  # noqa: BLE001
            # Undo a half-done registration so the broken group does not show up as a choice.
            for key in set(subparsers.choices) - set(before):
                del subparsers.choices[key]
            subparsers._choices_actions[:] = [a for a in subparsers._choices_actions if a.dest in before]
            _warn(f"command group '{name}' unavailable: register failed: {type(exc).__name__}: {_one_line(exc)}")
    if not subparsers.choices:
        parser.epilog = 'No command group is available (installed packages register them: gwnav.groups entry points).'
    return parser


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else ''


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``), run the selected command and return its exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, 'func', None)
    if func is None:
        # No (leaf) command given: help of the deepest parser reached, exit 2.
        getattr(args, '_gwnav_parser', parser).print_help(sys.stderr)
        return EXIT_USAGE
    try:
        code = func(args)
    except KeyboardInterrupt:
        print('gwnav: interrupted', file=sys.stderr)
        return 130
    if code is None:
        return EXIT_OK
    if isinstance(code, bool) or not isinstance(code, int):
        _warn(f'command returned {code!r} instead of an exit code; treating it as failure')
        return EXIT_FAILURE
    return code


if __name__ == '__main__':
    sys.exit(main())
