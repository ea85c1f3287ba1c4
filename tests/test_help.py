"""``--help`` of ``warpskin`` and of every command: exit 0, a usage line, every option explained."""

from __future__ import annotations

import argparse

import pytest

from warpskin import cli


def subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = cli.build_parser()
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


def test_every_command_is_registered():
    assert set(subparsers()) == set(cli.COMMANDS)
    assert {"decompose", "evaluate", "info"} <= set(cli.COMMANDS)


def test_top_level_help_lists_every_command(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["--help"])
    assert info.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith("usage: warpskin")
    for name in cli.COMMANDS:
        assert name in text, name


@pytest.mark.parametrize("command", cli.COMMANDS)
def test_command_help(command, capsys):
    with pytest.raises(SystemExit) as info:
        cli.main([command, "--help"])
    assert info.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith(f"usage: warpskin {command}")
    parser = subparsers()[command]
    assert parser.description and parser.epilog and "Example" in parser.epilog
    for action in parser._actions:
        for option in action.option_strings:
            assert option in text, option
        if not isinstance(action, argparse._HelpAction):
            assert action.help, f"{command}: {action.dest} has no help text"
    for option in ("--json", "--quiet"):
        assert option in text, f"{command} lacks {option}"


@pytest.mark.parametrize("command", ["evaluate", "info"])
def test_help_runs_without_warp(command):
    """Help of the commands that need no Warp does not import it (checked in a fresh interpreter)."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from warpskin import cli\n"
        "try:\n"
        f"    cli.main([{command!r}, '--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "assert 'warp' not in sys.modules\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
