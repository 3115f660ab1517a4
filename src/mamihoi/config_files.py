"""The YAML configs shipped inside the package (``mamihoi/configs/*.yaml``), found with :mod:`importlib.resources`.

They are package data, so a ``pip install`` has them as well as a source checkout; the repository's top-level
``configs/`` holds identical copies for the commands of the README (a test keeps the two in step).
``mamihoi config list|print NAME|copy NAME DEST`` (see :func:`main`) gives a user one to edit.

``base.yaml`` holds the paper's settings and full model; every other config is an *overlay* on it that states
only its difference, composed by LightningCLI from two ``--config`` options
(``mamihoi fit --config configs/base.yaml --config configs/chois.yaml``). An overlay names its base in its header
comment (``# Overlay on base.yaml ...``, read by :func:`overlay_base`), so the command line can refuse an
overlay given without its base.
Importing this module needs neither torch nor Lightning.
"""

from __future__ import annotations

import re
import shutil
import sys
from collections.abc import Sequence
from importlib import resources
from pathlib import Path

__all__ = ["config_names", "config_path", "config_text", "copy_config", "main", "overlay_base", "check_overlays"]

_OVERLAY = re.compile(r"^#.*\b[Oo]verlay on (\S+\.yaml)")


def _folder():
    return resources.files("mamihoi") / "configs"


def config_names() -> list[str]:
    """File names of the shipped configs, sorted (``["chois.yaml", "demo.yaml", ...]``)."""
    return sorted(entry.name for entry in _folder().iterdir() if entry.name.endswith(".yaml"))


def _entry(name: str):
    """The shipped config ``name`` (with or without ``.yaml``); a clear error if there is none."""
    file_name = name if name.endswith(".yaml") else f"{name}.yaml"
    entry = _folder() / file_name
    if not entry.is_file():
        raise FileNotFoundError(f"no shipped config {name!r}; choose from {', '.join(config_names())} "
                                "(`mamihoi config list`)")
    return entry


def config_path(name: str) -> Path:
    """Filesystem path of the shipped config ``name`` (``"demo"`` or ``"demo.yaml"``), to pass as ``--config``.

    Raises ``FileNotFoundError`` for an unknown name, and ``RuntimeError`` when the package is not unpacked on
    disk (a zip import), where :func:`copy_config` still works.
    """
    entry = _entry(name)
    path = Path(str(entry))
    if not path.is_file():
        raise RuntimeError(f"the shipped config {entry.name} is not a file on disk (package imported from an "
                           "archive); write a copy with `mamihoi config copy NAME DEST`")
    return path


def config_text(name: str) -> str:
    """The YAML text of the shipped config ``name``."""
    return _entry(name).read_text(encoding="utf-8")


def copy_config(name: str, dest: str | Path, *, overwrite: bool = False) -> Path:
    """Write the shipped config ``name`` to ``dest`` (a file, or an existing folder to write it into).

    Returns the written path. Refuses to replace an existing file unless ``overwrite``.
    """
    entry = _entry(name)
    target = Path(dest)
    if target.is_dir():
        target = target / entry.name
    if target.exists() and not overwrite:
        raise FileExistsError(f"{target} exists; pass --force to replace it or choose another DEST")
    if not target.parent.is_dir():
        raise FileNotFoundError(f"folder {target.parent} does not exist; create it or choose another DEST")
    with resources.as_file(entry) as source:
        shutil.copyfile(source, target)
    return target


def overlay_base(path: str | Path) -> str | None:
    """The base config file name an overlay declares in its header comment (``"base.yaml"``), or None."""
    try:
        lines = Path(path).expanduser().read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError):
        return None  # jsonargparse reports an unreadable --config itself
    for line in lines:
        if not line.startswith("#"):
            return None
        if match := _OVERLAY.match(line):
            return match.group(1)
    return None


def check_overlays(args: Sequence[str]) -> str | None:
    """One line when a ``--config`` overlay comes without its base before it on the command line, else None."""
    given: list[str] = []
    for i, arg in enumerate(args):
        value = arg.split("=", 1)[1] if arg.startswith("--config=") else (
            args[i + 1] if arg == "--config" and i + 1 < len(args) else None)
        if value is None:
            continue
        base = overlay_base(value)
        if base is not None and base not in [Path(g).name for g in given]:
            folder = Path(value).parent
            return (f"--config {value} is an overlay on {base}: give the base first, "
                    f"--config {folder / base} --config {value}")
        given.append(value)
    return None


USAGE = """usage: mamihoi config {list,print,path,copy} ...

The configs shipped with mamihoi (the README's configs/*.yaml):
  mamihoi config list                       names and first comment line of each
  mamihoi config print NAME                 the YAML text (NAME: demo or demo.yaml)
  mamihoi config path NAME                  its path inside the installed package, for --config
  mamihoi config copy NAME DEST [--force]   write it to DEST (a file, or a folder) to edit
"""


def _summary(name: str) -> str:
    first = next((line for line in config_text(name).splitlines() if line.startswith("#")), "")
    return first.lstrip("# ").strip()


def main(argv: Sequence[str]) -> int:
    """``mamihoi config ...``; returns the exit code (2 with a one-line error for bad arguments)."""
    args = list(argv)
    force = "--force" in args
    args = [a for a in args if a != "--force"]
    if not args or args[0] in ("-h", "--help"):
        sys.stdout.write(USAGE)
        return 0
    command, rest = args[0], args[1:]
    expected = {"list": 0, "print": 1, "path": 1, "copy": 2}
    if command not in expected:
        sys.stderr.write(f"mamihoi config: unknown command {command!r}; choose from {', '.join(expected)} "
                         "(see `mamihoi config --help`)\n")
        return 2
    if len(rest) != expected[command]:
        sys.stderr.write(f"mamihoi config {command}: expected {expected[command]} argument(s), got {len(rest)} "
                         "(see `mamihoi config --help`)\n")
        return 2
    try:
        if command == "list":
            names = config_names()
            width = max(map(len, names))
            sys.stdout.write("".join(f"{n:<{width}}  {_summary(n)}\n" for n in names))
        elif command == "print":
            sys.stdout.write(config_text(rest[0]))
        elif command == "path":
            sys.stdout.write(f"{config_path(rest[0])}\n")
        else:
            sys.stdout.write(f"wrote {copy_config(rest[0], rest[1], overwrite=force)}\n")
    except (FileNotFoundError, FileExistsError, RuntimeError) as error:
        sys.stderr.write(f"mamihoi config {command}: {error}\n")
        return 1
    return 0
