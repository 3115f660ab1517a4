"""The package layers: no module imports from a layer above its own (docs/concepts/layout.md draws them).

Every ``import`` in ``src/mamihoi`` is read with :mod:`ast`, including imports inside functions (a lazy import is
still a dependency), and checked against :data:`LAYERS`. Packages on one layer do not import each other either.
The picture and the import table of docs/concepts/layout.md are parsed and compared with :data:`LAYERS` and the
imports found, so the page cannot drift from the code.
"""

from __future__ import annotations

import ast
import re
from collections import defaultdict
from pathlib import Path

import pytest

import mamihoi

PACKAGE_ROOT = Path(mamihoi.__file__).parent

# layer number of each top-level package or module of mamihoi; lower layers never import higher or equal ones
LAYERS: dict[str, int] = {
    "adapters": 0, "body": 0, "config_files": 0, "_exports": 0, "_io": 0, "_options": 0,
    "format": 1,
    "data": 2, "models": 2,
    "diffusion": 3, "metrics": 3, "viz": 3, "analysis": 3,
    "synthetic": 4,
    "lightning": 5,
    "pipeline": 6,
    "cli": 7, "__main__": 8,
}


def _top(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if parts[0] == "mamihoi" and len(parts) > 1 else None


def _imports(path: Path, source: str | None = None) -> list[tuple[int, str]]:
    """(line, imported top-level package) of every mamihoi import in ``path`` (or in ``source``, read as that file)."""
    package = ".".join(("mamihoi",) + path.relative_to(PACKAGE_ROOT).with_suffix("").parts)
    if path.name == "__init__.py":
        package += ".__init__"
    found = []
    for node in ast.walk(ast.parse(path.read_text() if source is None else source, str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, _top(alias.name)) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = package.split(".")[: -node.level]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            top = _top(name)
            if top is None and name == "mamihoi":
                found += [(node.lineno, alias.name) for alias in node.names  # submodules, not __version__
                          if (PACKAGE_ROOT / alias.name).is_dir() or (PACKAGE_ROOT / f"{alias.name}.py").is_file()]
            else:
                found.append((node.lineno, top))
    return [(line, top) for line, top in found if top is not None]


def _sources() -> list[Path]:
    return sorted(p for p in PACKAGE_ROOT.rglob("*.py") if p.relative_to(PACKAGE_ROOT) != Path("__init__.py"))


def test_every_package_has_a_layer():
    tops = {p.relative_to(PACKAGE_ROOT).parts[0].removesuffix(".py") for p in _sources()}
    assert tops <= set(LAYERS), f"give these a layer in LAYERS: {sorted(tops - set(LAYERS))}"


@pytest.mark.parametrize("path", _sources(), ids=lambda p: str(p.relative_to(PACKAGE_ROOT)))
def test_no_import_from_a_layer_above(path):
    own = path.relative_to(PACKAGE_ROOT).parts[0].removesuffix(".py")
    bad = [f"line {line}: {own} (layer {LAYERS[own]}) imports {top} (layer {LAYERS.get(top)})"
           for line, top in _imports(path)
           if top != own and (top not in LAYERS or LAYERS[top] >= LAYERS[own])]
    assert not bad, f"{path.relative_to(PACKAGE_ROOT)}: " + "; ".join(bad)


def test_the_checker_sees_lazy_and_relative_imports():
    """The parser must catch an import inside a function and a relative one, or the test above proves nothing."""
    probe = PACKAGE_ROOT / "data" / "probe.py"
    source = "import torch\n\ndef f():\n    from mamihoi.lightning import module\n\nfrom ..viz import preview\nfrom . import bps\n"
    assert sorted(top for _, top in _imports(probe, source)) == ["data", "lightning", "viz"]


LAYOUT_PAGE = PACKAGE_ROOT.parents[1] / "docs" / "concepts" / "layout.md"
_LAYER_LINE = re.compile(r"( layer (\d+)\s+)(\S.*?)(\s{2,})\S")


def picture_layers(text: str) -> dict[str, int]:
    """``{package: layer}`` drawn by the first ``text`` block of a layout page.

    The first line fixes the columns: the package column starts after ``layer N`` and ends where the description
    starts (after two or more spaces). Lines without ``layer N`` continue the layer above; names in the package
    column are split on ``|`` and ``,``.
    """
    block = text.split("```text\n", 1)[1].split("```", 1)[0].splitlines()
    first = _LAYER_LINE.match(block[0])
    assert first, f"the picture's first line must read ' layer N   names   description', got {block[0]!r}"
    names_at, descriptions_at = len(first.group(1)), first.end(4)
    layers: dict[str, int] = {}
    layer = None
    for line in block:
        head = line[:names_at].strip()
        if head:
            assert re.fullmatch(r"layer \d+", head), f"picture: {line!r} does not start with 'layer N' or blanks"
            layer = int(head.split()[1])
        cell = line[names_at:descriptions_at]
        assert not cell.rstrip() or cell.endswith(" "), f"picture: the names overrun their column in {line!r}"
        for name in re.findall(r"[A-Za-z_]\w*", cell):
            assert name not in layers, f"picture: {name} is drawn twice"
            layers[name] = layer
    return layers


def table_imports(text: str) -> dict[str, set[str]]:
    """``{package: packages of ours it imports}`` from the last column of the page's table rows
    ``| `mamihoi.NAME` | holds | imports |`` (parenthesised remarks dropped, ``nothing`` = none)."""
    out = {}
    for name, cell in re.findall(r"^\| `mamihoi\.(\w+)` \|.*\| ([^|]*) \|$", text, flags=re.MULTILINE):
        cell = re.sub(r"\([^)]*\)", "", cell)
        out[name] = {n.strip() for n in cell.split(",") if n.strip() and n.strip() != "nothing"}
    return out


def test_the_layout_picture_draws_every_package_on_its_layer():
    drawn = picture_layers(LAYOUT_PAGE.read_text())
    wrong = {name: (drawn.get(name), LAYERS.get(name)) for name in set(drawn) | set(LAYERS)
             if drawn.get(name) != LAYERS.get(name)}
    assert not wrong, f"{LAYOUT_PAGE.name}: (drawn layer, LAYERS layer) differ for {wrong}"


def test_the_layout_table_lists_what_each_package_imports():
    found: dict[str, set[str]] = defaultdict(set)
    for path in _sources():
        own = path.relative_to(PACKAGE_ROOT).parts[0].removesuffix(".py")
        found[own] |= {top for _, top in _imports(path) if top != own}
    listed = table_imports(LAYOUT_PAGE.read_text())
    assert set(listed) == set(LAYERS), f"{LAYOUT_PAGE.name}: table rows differ from LAYERS: {set(listed) ^ set(LAYERS)}"
    wrong = {name: f"imports {sorted(found[name])}, the table says {sorted(listed[name])}" for name in LAYERS
             if found[name] != listed[name]}
    assert not wrong, f"{LAYOUT_PAGE.name}: update the 'imports (of ours)' column: {wrong}"


def test_the_picture_parser_reads_columns_and_continuation_lines():
    """A known picture: continuation lines keep the layer, '|' and ',' split names, descriptions are ignored."""
    text = ("```text\n layer 2   data | models   reader | denoiser\n"
            "           | viz           | io, body words\n layer 0   body, _io       skeleton\n```\n")
    assert picture_layers(text) == {"data": 2, "models": 2, "viz": 2, "body": 0, "_io": 0}
    with pytest.raises(AssertionError, match="overrun"):
        picture_layers("```text\n layer 1   format   vocab\n layer 0   adapters_long words\n```\n")
