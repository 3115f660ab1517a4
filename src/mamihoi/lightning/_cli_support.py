"""Glue of the ``mamihoi`` command line: short argument errors with suggestions, checkpoint checks, run folders.

Kept apart from :mod:`mamihoi.lightning.cli` so that file reads as the policy (what a checkpoint decides, what
the command line decides, when a command refuses to run) and this one as the mechanics.
"""

from __future__ import annotations

import difflib
import importlib
import inspect
import re
import shutil
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, NoReturn

from jsonargparse import DefaultHelpFormatter
from lightning.pytorch.cli import LightningArgumentParser

__all__ = [
    "ARCHITECTURE_KEYS", "CheckpointError", "MaMiHOIArgumentParser", "architecture_differences",
    "architecture_settings", "as_plain", "read_checkpoint",
    "remove_stray_folder", "short_error", "suggest",
]

#: the model arguments (dotted: group.option) a checkpoint decides (its weights only fit them); every other model
#: argument (samplers, guidance, metric protocol, seeds, loss weights...) comes from the config and the command line
ARCHITECTURE_KEYS: tuple[str, ...] = ("denoiser", "objective.num_train_timesteps")
#: denoiser arguments (dotted: group.option) set by the data (``data.windows.length`` -> ``backbone.max_frames``),
#: not by the checkpoint
LINKED_DENOISER_KEYS: tuple[str, ...] = ("backbone.max_frames",)
#: ``ckpt_path`` values Lightning resolves itself (not files)
SPECIAL_CKPT_PATHS: tuple[str, ...] = ("best", "last", "hpc", "registry")
#: what a config-only run folder holds (a run that failed before writing anything of its own)
CONFIG_ONLY_FILES: frozenset[str] = frozenset({"config.yaml", "hparams.yaml"})


class CheckpointError(ValueError):
    """A ``--ckpt_path`` that is missing or is not a HOIDiffusionModule checkpoint (message: one line)."""


#: longest option description in ``--help`` (the docstrings and docs have the rest)
_HELP_CHARS = 80


class ShortHelpFormatter(DefaultHelpFormatter):
    """``--help`` that fits a screen or two: a one-line usage, each option's first sentence with its type and
    default, 120 columns, and no "known subclasses" lists (``--<option>.help CLASS`` shows a class's options)."""

    def __init__(self, prog: str, **kwargs: Any) -> None:
        kwargs.setdefault("width", 120)
        kwargs.setdefault("max_help_position", 44)
        super().__init__(prog, **kwargs)

    def _format_usage(self, usage: Any, actions: Any, groups: Any, prefix: str | None) -> str:
        prog = str(self._prog).replace(" [options]", "")
        if prefix == "":  # argparse asks for the prefix of a subcommand's prog ("mamihoi fit")
            return prog
        return f"{prefix or 'usage: '}{prog} [-h] [-c CONFIG] [--print_config] [--GROUP.OPTION VALUE ...]\n\n"

    def _get_help_string(self, action: Any) -> str:
        full = action.help
        if isinstance(full, str) and full:
            first = " ".join(full.split())
            cut = re.search(r"(?<![.=(e]\.g)(?<!i\.e)\.\s", first)  # the first sentence
            first = first[: cut.start() + 1] if cut else first
            action.help = first if len(first) <= _HELP_CHARS else first[: first.rfind(" ", 0, _HELP_CHARS)] + " ..."
        try:
            text = super()._get_help_string(action)
        finally:
            action.help = full
        return re.sub(r", known subclasses: [^)]*", "", text)

    def _get_type_str(self, action: Any) -> str | None:
        type_str = super()._get_type_str(action)
        return type_str if type_str is None or len(type_str) <= 48 else None  # long unions: see the docs


class MaMiHOIArgumentParser(LightningArgumentParser):
    """LightningArgumentParser with no option abbreviations, errors of two lines (no usage dump) and a short
    ``--help`` (:class:`ShortHelpFormatter`).

    ``--trainer.max_step 5`` is an error (with "did you mean --trainer.max_steps?"), not ``max_steps``.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("allow_abbrev", False)
        kwargs.setdefault("formatter_class", ShortHelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str, ex: Exception | None = None) -> NoReturn:
        from jsonargparse._common import debug_mode_active

        parser = getattr(ex, "subcommand_parser", None) or self
        text = short_error(message, parser)
        if not self.exit_on_error or debug_mode_active():
            super().error(text, ex)  # raises ArgumentError (in-process use, e.g. cli_main(..., run=False))
        prog = str(parser.prog).replace(" [options]", "")
        sys.stderr.write(f"{prog}: error: {text}\n  (`{prog} --help` lists every option)\n")
        self.exit(2)


def _options(parser: Any) -> list[str]:
    """Every long option of ``parser`` (``--model.objective.fk_weight``...)."""
    return [o for o in getattr(parser, "_option_string_actions", {}) if o.startswith("--")]


def suggest(name: str, candidates: Iterable[str]) -> str | None:
    """The candidate closest to a mistyped ``name`` (None when none is close)."""
    found = difflib.get_close_matches(name, list(candidates), n=1, cutoff=0.75)
    return found[0] if found else None


def _class_options(class_path: str) -> list[str]:
    module, _, name = class_path.rpartition(".")
    try:
        cls = getattr(importlib.import_module(module), name)
        return [p for p in inspect.signature(cls).parameters if p not in ("self", "args", "kwargs")]
    except (ImportError, AttributeError, ValueError, TypeError):
        return []


def short_error(message: str, parser: Any) -> str:
    """One line for a jsonargparse error message, with "did you mean ..." for a mistyped option."""
    hint = None
    if match := re.search(r"unrecognized arguments: (.*)", message):
        given = [t.split("=", 1)[0] for t in match.group(1).split() if t.startswith("--")]
        close = {g: suggest(g, _options(parser)) for g in given}
        hint = " / ".join(s for s in close.values() if s)
    elif match := re.search(r"(Group|Subcommand) '([\w.]+)' does not accept option '([\w.]+)'", message):
        kind, group, option = match.groups()
        key = f"{group}.{option}" if kind == "Group" else option
        message = f"unknown key {key!r} (in a config file or --config value)"
        close = suggest(f"--{key}", _options(parser))
        hint = close and close[2:]
    elif match := re.search(r"Problem with given class_path '([\w.]+)':\s*Option '(\w+)' is not accepted",
                            message):
        class_path, option = match.groups()
        key = re.search(r'Parser key "([\w.]+)"', message)
        close = suggest(option, _class_options(class_path))
        where = f"{key.group(1)}: " if key else ""
        message = f"{where}{class_path} has no option {option!r}"
        hint = close and f"{key.group(1) + '.init_args.' if key else ''}{close}"
    text = " ".join(line.strip() for line in message.strip().splitlines() if line.strip())
    if len(text) > 400:
        text = text[:397] + "..."
    return f"{text}; did you mean {hint}?" if hint else text


def read_checkpoint(path: str | Path, *, weights_only: bool = True) -> dict[str, Any]:
    """The contents of a Lightning checkpoint file; a one-line :class:`CheckpointError` when it is not one.

    ``weights_only``: as ``torch.load`` (``--weights_only false`` for a checkpoint holding arbitrary objects).
    """
    import pickle
    import zipfile

    import torch

    file = Path(path).expanduser()
    if not file.exists():
        raise CheckpointError(f"--ckpt_path {file}: no such file (a fit writes <trainer.default_root_dir>/"
                              "checkpoints/last.ckpt)")
    if file.is_dir():
        raise CheckpointError(f"--ckpt_path {file}: is a folder; give the .ckpt file in it")
    with file.open("rb") as handle:
        head = handle.read(64)
    if head[:2] != b"PK" and head[:1] != b"\x80":  # torch.save writes a zip archive (old versions a pickle)
        kind = "empty" if not head else "a text file" if _is_text(head) else "not a zip archive"
        raise CheckpointError(f"--ckpt_path {file}: not a PyTorch checkpoint ({kind}; torch.save writes a zip "
                              "archive)")
    try:
        payload = torch.load(file, map_location="cpu", weights_only=weights_only)
    except (RuntimeError, EOFError, OSError, ValueError, pickle.UnpicklingError, zipfile.BadZipFile) as error:
        reason = (str(error).strip().splitlines() or [type(error).__name__])[0].split(". ")[0]
        if "Weights only load failed" in reason:
            reason += "; if you trust the file, add --weights_only false"
        raise CheckpointError(f"--ckpt_path {file}: not a readable PyTorch checkpoint (corrupt or truncated?): "
                              f"{reason[:200]}") from None
    if not isinstance(payload, Mapping) or "state_dict" not in payload:
        kind = type(payload).__name__ if not isinstance(payload, Mapping) else "dict without 'state_dict'"
        raise CheckpointError(f"--ckpt_path {file}: holds a {kind}, not a Lightning checkpoint (for a bare "
                              "MaMiHOI state dict use --model.init_from_baseline with fit)")
    return dict(payload)


def _is_text(head: bytes) -> bool:
    try:
        head.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return all(b >= 32 or b in b"\t\n\r" for b in head)


def as_plain(value: Any) -> Any:
    """A jsonargparse Namespace (or anything holding them) as plain dicts and lists."""
    if hasattr(value, "as_dict"):
        value = value.as_dict()
    if isinstance(value, Mapping):
        return {str(k): as_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [as_plain(v) for v in value]
    return value


def _lookup(args: Mapping[str, Any], key: str) -> Any:
    """``args["objective"]["num_train_timesteps"]`` for ``key="objective.num_train_timesteps"`` (None if absent)."""
    value: Any = args
    for part in key.split("."):
        value = as_plain(value)
        value = value.get(part) if isinstance(value, Mapping) else None
    return value


def architecture_settings(stored: Mapping[str, Any]) -> dict[str, Any]:
    """The :data:`ARCHITECTURE_KEYS` a checkpoint's (upgraded) ``hyper_parameters`` hold, nested as the model
    config (``{"denoiser": ..., "objective": {"num_train_timesteps": 1000}}``)."""
    out: dict[str, Any] = {}
    for key in ARCHITECTURE_KEYS:
        value = _lookup(stored, key)
        if value is not None:
            *groups, name = key.split(".")
            target = out
            for group in groups:
                target = target.setdefault(group, {})
            target[name] = value
    return out


def architecture_differences(stored: Mapping[str, Any], configured: Mapping[str, Any]) -> list[str]:
    """``key=stored (configured)`` for every architecture argument on which the config disagrees with a checkpoint.

    ``stored``: the checkpoint's (upgraded) ``hyper_parameters``; ``configured``: the parsed ``model`` config.
    """
    out = []
    for key in ARCHITECTURE_KEYS:
        if _lookup(stored, key) is None:
            continue
        ours, theirs = as_plain(_lookup(configured, key)), as_plain(_lookup(stored, key))
        if key != "denoiser" or not isinstance(ours, Mapping) or not isinstance(theirs, Mapping):
            if ours is not None and ours != theirs:
                out.append(f"{key}={theirs!r} (config: {ours!r})")
            continue
        if not _same_class(ours.get("class_path"), theirs.get("class_path")):
            out.append(f"denoiser={theirs.get('class_path')} (config: {ours.get('class_path')})")
            continue
        raw_mine, raw_stored = ours.get("init_args") or {}, theirs.get("init_args") or {}
        for name in sorted(set(raw_mine) & set(raw_stored)):  # an adapter group present in one only
            if (raw_mine[name] is None) != (raw_stored[name] is None):
                out.append(f"denoiser.{name}={raw_stored[name]!r} (config: {raw_mine[name]!r})")
        mine, stored_args = _dotted(raw_mine), _dotted(raw_stored)
        for name in sorted(set(mine) & set(stored_args)):
            if name not in LINKED_DENOISER_KEYS and mine[name] != stored_args[name]:
                out.append(f"denoiser.{name}={stored_args[name]!r} (config: {mine[name]!r})")
    return out


def _same_class(a: Any, b: Any) -> bool:
    """Whether two class paths name one class (``mamihoi.models.MaMiHOI`` is ``mamihoi.models.mamihoi.MaMiHOI``)."""
    if a == b:
        return True
    try:
        found = [getattr(importlib.import_module(str(p).rpartition(".")[0]), str(p).rpartition(".")[2]) for p in (a, b)]
    except (ImportError, AttributeError, ValueError):
        return False
    return found[0] is found[1]


def _dotted(args: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested option groups as dotted keys: ``{"backbone": {"dim": 8}} -> {"backbone.dim": 8}``."""
    out: dict[str, Any] = {}
    for key, value in args.items():
        if isinstance(value, Mapping) and "class_path" not in value:
            out.update(_dotted(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def remove_stray_folder(folder: Path) -> bool:
    """Delete ``folder`` when it holds nothing but the files a run writes before its first step (its config).

    Only for a folder this invocation created: the caller checks it did not exist before. Returns whether it did.
    """
    if not folder.is_dir():
        return False
    entries = list(folder.rglob("*"))
    if any(p.is_file() and p.name not in CONFIG_ONLY_FILES for p in entries):
        return False
    shutil.rmtree(folder)
    return True
