"""The gsg command line: every subcommand documents itself, exit codes follow the contract."""

from __future__ import annotations

import importlib
import json
import pkgutil
import subprocess
import sys

import pytest

import gsg_core.cli as cli_pkg
from gsg_core.cli.main import GROUPS, main


def _commands() -> list[list[str]]:
    out = []
    for info in pkgutil.iter_modules(cli_pkg.__path__):
        if not info.name.startswith("cmd_"):
            continue
        name = info.name[4:]
        group = next((g for g in GROUPS if name.startswith(g + "_")), None)
        out.append([group, name[len(group) + 1 :]] if group else [name])
    return sorted(out)


def test_every_subcommand_module_has_the_contract():
    for info in pkgutil.iter_modules(cli_pkg.__path__):
        if info.name.startswith("cmd_"):
            mod = importlib.import_module(f"gsg_core.cli.{info.name}")
            assert isinstance(mod.HELP, str) and mod.HELP, info.name
            assert callable(mod.add_arguments) and callable(mod.run), info.name


@pytest.mark.parametrize("argv", _commands(), ids=lambda a: " ".join(a))
def test_help_of_every_subcommand_has_an_example(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "example" in text.lower(), f"`gsg {' '.join(argv)} --help` shows no example"


def test_no_command_is_a_usage_error(capsys):
    assert main([]) == 2


def test_unknown_command_is_a_usage_error():
    with pytest.raises(SystemExit) as exc:
        main(["frobnicate"])
    assert exc.value.code == 2


def test_plugins_json_is_one_object_on_stdout():
    out = subprocess.run(
        [sys.executable, "-m", "gsg_core.cli.main", "plugins", "--json"],
        capture_output=True,
        text=True,
        check=True,
    )
    data = json.loads(out.stdout)
    assert set(data) == {"plugins", "broken"}


def test_verbosity_flags_work_before_and_after_the_subcommand():
    from gsg_core.cli.main import build_parser

    p = build_parser()
    assert p.parse_args(["-q", "plugins"]).quiet is True
    assert p.parse_args(["plugins", "-q"]).quiet is True
    assert p.parse_args(["plugins", "-v"]).verbose is True
    args = p.parse_args(["plugins"])
    assert args.quiet is False and args.verbose is False
