"""The `mamihoi` entry point: version and help answer without importing Lightning; subcommands dispatch."""

import subprocess
import sys

from mamihoi import __version__
from mamihoi.cli import main


def test_version_flag(capsys) -> None:
    assert main(["--version"]) == 0
    assert __version__ in capsys.readouterr().out


def test_module_entry_point_prints_help() -> None:
    out = subprocess.run([sys.executable, "-m", "mamihoi"], capture_output=True, text=True, check=True).stdout
    assert "usage: mamihoi" in out
    assert all(name in out for name in ("fit", "validate", "test", "predict", "demo", "config"))


def test_help_and_version_do_not_import_lightning() -> None:
    code = ("import sys; from mamihoi.cli import main; main(['--help']); main(['--version']); "
            "print('LOADED' if 'lightning' in sys.modules or 'torch' in sys.modules else 'LEAN')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().endswith("LEAN")


def test_unknown_subcommand_is_an_error(capsys) -> None:
    assert main(["train"]) == 2
    assert "unknown subcommand 'train'" in capsys.readouterr().err


def test_help_lists_every_subcommand_once_with_one_line(capsys) -> None:
    from mamihoi.cli import ALL_SUBCOMMANDS

    assert main(["--help"]) == 0
    text = capsys.readouterr().out
    block = text.split("subcommands:\n", 1)[1].split("\n\n", 1)[0].splitlines()
    assert [line.split()[0] for line in block] == list(ALL_SUBCOMMANDS)
    assert {"generate", "view"} <= set(ALL_SUBCOMMANDS)
    assert "{" + ",".join(ALL_SUBCOMMANDS) + "}" in text.splitlines()[0]
    assert main(["train"]) == 2
    assert capsys.readouterr().err.strip().endswith(f"choose from {', '.join(ALL_SUBCOMMANDS)} (see `mamihoi --help`)")
