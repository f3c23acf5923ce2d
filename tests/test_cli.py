"""Every subcommand explains itself and refuses bad invocations with a usage error.

``--help`` of every subcommand exits 0 and prints its usage; an unknown option, a
missing positional and a non-number given to every numeric option exit 2 with a usage
message naming the problem -- never a traceback.  The subcommands are read from the
real parser, so a new one is covered without editing this file.
"""

import argparse
import subprocess
import sys

import pytest

from scancell import cli


def _subparsers():
    parser = cli.build_parser()
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return action.choices


COMMANDS = sorted(_subparsers())


def _run(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


def test_the_command_list_holds_every_job():
    for name in ("demo", "ik", "map", "compare", "simulate", "scan", "table-emulator", "table-bridge"):
        assert name in COMMANDS


def test_top_level_help_lists_every_command(capsys):
    code, out, _ = _run(["--help"], capsys)
    assert code == 0
    for name in COMMANDS:
        assert name in out


@pytest.mark.parametrize("command", COMMANDS)
def test_help_of_every_subcommand(command, capsys):
    code, out, err = _run([command, "--help"], capsys)
    assert code == 0, err
    assert out.startswith(f"usage: scancell {command}")
    sub = _subparsers()[command]
    assert sub.description, f"scancell {command} --help has no description"
    for action in sub._actions:
        if action.option_strings and action.default not in (None, False, [], argparse.SUPPRESS) and action.help:
            # An option with a default says what it is (argparse's %(default)s or words).
            assert "default" in action.help or "%(default)" in action.help, (command, action.option_strings)


@pytest.mark.parametrize("command", COMMANDS)
def test_bad_invocations_of_every_subcommand_are_usage_errors(command, capsys):
    code, _, err = _run([command, "--no-such-option"], capsys)
    # A usage error of the subcommand itself (its own usage line): unknown option, or a
    # required one missing first.
    assert code == 2 and f"scancell {command}: error:" in err and f"usage: scancell {command}" in err
    assert "Traceback" not in err and ("--no-such-option" in err or "required" in err)
    sub = _subparsers()[command]
    positionals = [a for a in sub._actions if not a.option_strings]
    required = [a for a in sub._actions if a.option_strings and a.required]
    if positionals or required:  # missing arguments
        code, _, err = _run([command], capsys)
        assert code == 2 and "required" in err and "Traceback" not in err
    for action in sub._actions:
        if action.option_strings and action.type in (int, float):
            code, _, err = _run([command, action.option_strings[0], "not-a-number"], capsys)
            assert code == 2, (command, action.option_strings)
            assert "invalid" in err and "not-a-number" in err and "Traceback" not in err


def test_ik_help_through_the_console_entry_point():
    """The historical crash: a tuple metavar on a positional (Python 3.10/3.11)."""
    exe = [sys.executable, "-m", "scancell.cli"]
    r = subprocess.run([*exe, "ik", "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "X Y Z YAW PITCH ROLL" in r.stdout, r.stderr



def test_ik_missing_numbers_and_a_real_solve(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["ik", "1", "2"])
    assert exc.value.code == 2 and "required: Z, YAW, PITCH, ROLL" in capsys.readouterr().err
    assert cli.main(["ik", "--", "-100", "0", "200", "0", "180", "0"]) == 0
    assert "RIGHTY ABOVE NOFLIP" in capsys.readouterr().out
