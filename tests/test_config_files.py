"""The configs ship inside the package: `mamihoi config`, the wheel's contents, and the repository's configs/."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from mamihoi.cli import main
from mamihoi.config_files import config_names, config_path, config_text, copy_config

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "src" / "mamihoi" / "configs"
TOP_LEVEL = REPO / "configs"


def test_top_level_configs_are_the_shipped_ones() -> None:
    """configs/ (used by the README commands) and src/mamihoi/configs/ (package data) must not drift apart."""
    assert sorted(p.name for p in TOP_LEVEL.glob("*.yaml")) == sorted(p.name for p in SHIPPED.glob("*.yaml"))
    for path in TOP_LEVEL.glob("*.yaml"):
        assert path.read_bytes() == (SHIPPED / path.name).read_bytes(), (
            f"configs/{path.name} differs from src/mamihoi/configs/{path.name}; edit both (copy one over the other)")


def test_names_paths_and_text_come_from_the_package() -> None:
    assert config_names() == sorted(p.name for p in SHIPPED.glob("*.yaml"))
    assert config_path("demo") == config_path("demo.yaml") == (SHIPPED / "demo.yaml").resolve()
    assert config_text("mamihoi") == (SHIPPED / "mamihoi.yaml").read_text(encoding="utf-8")
    with pytest.raises(FileNotFoundError, match="no shipped config 'nope'.*demo.yaml"):
        config_path("nope")


def test_config_list_names_every_config(capsys) -> None:
    assert main(["config", "list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines] == sorted(p.name for p in SHIPPED.glob("*.yaml"))
    assert any(line.startswith("demo.yaml") and "offline demo" in line for line in lines)


def test_config_print_writes_the_yaml(capsys) -> None:
    assert main(["config", "print", "chois"]) == 0
    assert capsys.readouterr().out == (SHIPPED / "chois.yaml").read_text(encoding="utf-8")


def test_config_copy_to_a_folder_and_refuses_to_overwrite(tmp_path, capsys) -> None:
    assert main(["config", "copy", "demo.yaml", str(tmp_path)]) == 0
    assert (tmp_path / "demo.yaml").read_bytes() == (SHIPPED / "demo.yaml").read_bytes()
    assert f"wrote {tmp_path / 'demo.yaml'}" in capsys.readouterr().out
    (tmp_path / "demo.yaml").write_text("edited")
    assert main(["config", "copy", "demo", str(tmp_path / "demo.yaml")]) == 1
    assert "exists; pass --force" in capsys.readouterr().err
    assert (tmp_path / "demo.yaml").read_text() == "edited"
    assert main(["config", "copy", "demo", str(tmp_path / "demo.yaml"), "--force"]) == 0
    assert (tmp_path / "demo.yaml").read_bytes() == (SHIPPED / "demo.yaml").read_bytes()
    with pytest.raises(FileNotFoundError, match="does not exist"):
        copy_config("demo", tmp_path / "missing" / "x.yaml")


@pytest.mark.parametrize(("argv", "code", "message"), [
    (["config", "show", "demo"], 2, "unknown command 'show'"),
    (["config", "print"], 2, "expected 1 argument(s), got 0"),
    (["config", "print", "nope"], 1, "no shipped config 'nope'"),
])
def test_config_errors_are_one_line(argv, code, message, capsys) -> None:
    assert main(argv) == code
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_config_subcommand_does_not_import_torch() -> None:
    code = ("import sys; from mamihoi.cli import main; main(['config', 'list']); "
            "print('LOADED' if 'lightning' in sys.modules or 'torch' in sys.modules else 'LEAN')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().endswith("LEAN")


@pytest.mark.slow
def test_wheel_contains_the_configs(tmp_path) -> None:
    """A built wheel (what `pip install` gets) holds every config as mamihoi/configs/*.yaml."""
    source = tmp_path / "source"
    source.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(REPO / name, source / name)
    shutil.copytree(REPO / "src", source / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    result = subprocess.run([sys.executable, "-m", "pip", "wheel", str(source), "--no-deps", "--no-build-isolation",
                             "-q", "-w", str(tmp_path / "wheels")], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-2000:]
    (wheel,) = (tmp_path / "wheels").glob("mamihoi-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    expected = {f"mamihoi/configs/{p.name}" for p in TOP_LEVEL.glob("*.yaml")}
    assert expected and expected <= names, sorted(expected - names)
    assert "mamihoi/config_files.py" in names
    # Run from the unpacked wheel (no source checkout on the path): the demo and `mamihoi config` find them there.
    unpacked = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(unpacked)
    code = ("import mamihoi; from mamihoi.lightning.demo import find_demo_config; from mamihoi.cli import main; "
            "print(mamihoi.__file__); print(find_demo_config()); main(['config', 'path', 'mamihoi'])")
    env = {**os.environ, "PYTHONPATH": str(unpacked)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env,
                         cwd=tmp_path).stdout.splitlines()
    assert out[0].startswith(str(unpacked))
    assert out[1:] == [str(unpacked / "mamihoi" / "configs" / "demo.yaml"),
                       str(unpacked / "mamihoi" / "configs" / "mamihoi.yaml")]
