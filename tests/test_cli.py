import subprocess
import sys

from mamihoi import __version__
from mamihoi.cli import main


def test_version_flag(capsys) -> None:
    try:
        main(["--version"])
    except SystemExit as exit_:
        assert exit_.code == 0
    assert __version__ in capsys.readouterr().out


def test_module_entry_point_prints_help() -> None:
    out = subprocess.run([sys.executable, "-m", "mamihoi"], capture_output=True, text=True, check=True).stdout
    assert "usage: mamihoi" in out
