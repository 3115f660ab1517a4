"""The package layers: no module imports from a layer above its own (docs/concepts/layout.md draws them).

Every ``import`` in ``src/mamihoi`` is read with :mod:`ast`, including imports inside functions (a lazy import is
still a dependency), and checked against :data:`LAYERS`. Packages on one layer do not import each other either.
"""

from __future__ import annotations

import ast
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
