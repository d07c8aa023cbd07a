"""Every command and option of the installed gwnav says what it does in --help."""
import argparse

import pytest

from guidewire_bringup.cli import build_parser


def _undocumented(parser: argparse.ArgumentParser, name: str) -> list[str]:
    missing = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help for a in action._choices_actions}
            for cmd, sub in action.choices.items():
                if not helps.get(cmd):
                    missing.append(f'{name} {cmd}')
                missing += _undocumented(sub, f'{name} {cmd}')
        elif action.dest != 'help' and not action.help:
            missing.append(f"{name} {'/'.join(action.option_strings) or action.dest}")
    return missing


@pytest.mark.unit
def test_every_command_and_option_has_help():
    parser = build_parser()
    groups = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    assert groups and {'sim', 'policy', 'motion'} <= set(groups[0].choices)
    assert _undocumented(parser, 'gwnav') == []
