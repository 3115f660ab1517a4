"""One vocabulary (docs/glossary.md): the earlier names still work with a DeprecationWarning, and the library
itself never calls them (a call inside ``src/`` would warn in every user's run)."""

from __future__ import annotations

import ast
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

import mamihoi
from mamihoi.diffusion.long_sequence import module_window_sampler
from mamihoi.diffusion.objective import DiffusionObjective
from mamihoi.synthetic import ik

PACKAGE_ROOT = Path(mamihoi.__file__).parent
DOCS = Path(__file__).resolve().parents[1] / "docs"

#: deprecated attribute names (methods, properties, module functions) -> today's
RENAMED_ATTRIBUTES = {"normalize": "normalise", "denormalize": "denormalise", "needs_denormalize": "needs_denormalise",
                      "orthogonalize": "orthogonalise"}
#: deprecated keyword names -> today's
RENAMED_KEYWORDS = {"impose_known_last_step": "impose_last_step", "known": "waypoints",
                    "known_mask": "waypoint_mask", "denormalize": "denormalise"}
#: callees whose ``normalize`` is not ours (torch's, the standard library's, open_clip's keyword)
FOREIGN = ("functional", "F", "unicodedata", "encode_text")


def _dotted(node: ast.AST) -> str:
    if isinstance(node, ast.Attribute):
        return f"{_dotted(node.value)}.{node.attr}"
    return node.id if isinstance(node, ast.Name) else "?"


def deprecated_uses(source: str, filename: str) -> list[str]:
    """``file:line name`` of every use of an earlier name in ``source``: an attribute read, a called or imported
    function, or a keyword argument; a ``def`` of the alias or its ``renamed_keywords(old=new)`` is not a use."""
    found = []
    for node in ast.walk(ast.parse(source, filename)):
        if isinstance(node, ast.Attribute) and node.attr in RENAMED_ATTRIBUTES:
            if _dotted(node.value).split(".")[-1] not in FOREIGN:
                found.append(f"{filename}:{node.lineno} .{node.attr}")
        elif isinstance(node, ast.ImportFrom) and node.module == "mamihoi.synthetic.ik":
            found += [f"{filename}:{node.lineno} import {a.name}" for a in node.names if a.name in RENAMED_ATTRIBUTES]
        elif isinstance(node, ast.Call):
            callee = _dotted(node.func).split(".")
            if callee[-1] in FOREIGN or callee[-1] == "renamed_keywords":  # the alias's own declaration
                continue
            found += [f"{filename}:{node.lineno} {k.arg}=" for k in node.keywords if k.arg in RENAMED_KEYWORDS
                      and not (k.arg == "known" and callee[-1] not in ("sample", "DiffusionSampler"))]
    return sorted(found, key=lambda use: int(use.split(":")[-1].split(" ")[0]))


def _python_blocks(page: Path) -> str:
    blocks, inside = [], None
    for line in page.read_text().splitlines():
        if inside is None and line.strip() == "```python":
            inside = []
        elif inside is not None and line.strip() == "```":
            blocks.append("\n".join(inside))
            inside = None
        elif inside is not None:
            inside.append(line)
    return "\n".join(blocks)


def test_the_library_and_its_docs_use_todays_names() -> None:
    uses = [use for path in sorted(PACKAGE_ROOT.rglob("*.py"))
            for use in deprecated_uses(path.read_text(), str(path.relative_to(PACKAGE_ROOT)))]
    uses += [use for page in sorted(DOCS.rglob("*.md")) for use in deprecated_uses(_python_blocks(page), page.name)]
    assert not uses, f"earlier names used inside the project (use today's, see docs/glossary.md): {uses}"


def test_the_scan_finds_each_kind_of_use() -> None:
    """The scan itself, on a snippet with one use of each kind (and foreign ``normalize`` calls it must skip)."""
    snippet = ("from mamihoi.synthetic.ik import normalize\nrep.denormalize(x)\nobjective.needs_denormalize\n"
               "sample(m, c, s, impose_known_last_step=False)\nF.normalize(x)\ntorch.nn.functional.normalize(x)\n"
               "unicodedata.normalize('NFKD', s)\ndef normalize(self): ...\n"
               "@renamed_keywords('f', denormalize='denormalise')\ndef f(): ...\n")
    assert [use.split(" ", 1)[1] for use in deprecated_uses(snippet, "s.py")] == [
        "import normalize", ".denormalize", ".needs_denormalize", "impose_known_last_step="]


def test_the_us_aliases_warn_and_agree() -> None:
    objective = DiffusionObjective(fk_weight=1.0)
    with pytest.warns(DeprecationWarning, match="needs_denormalize is deprecated, use needs_denormalise"):
        assert objective.needs_denormalize is objective.needs_denormalise is True
    v, against = np.array([[3.0, 4.0, 0.0]]), np.array([[1.0, 0.0, 0.0]])
    with pytest.warns(DeprecationWarning, match="ik.normalize is deprecated, use normalise"):
        np.testing.assert_array_equal(ik.normalize(v), ik.normalise(v))
    with pytest.warns(DeprecationWarning, match="ik.orthogonalize is deprecated, use orthogonalise"):
        np.testing.assert_array_equal(ik.orthogonalize(v, against), [[0.0, 1.0, 0.0]])


def test_the_window_samplers_earlier_keyword_reaches_the_sampler() -> None:
    """``module_window_sampler(impose_known_last_step=)`` warns and sets what ``impose_last_step=`` sets: the
    window's sampler leaves the last step's imposed entries to the model."""
    seen = []
    module = SimpleNamespace(predict_sampler=SimpleNamespace(options=None),
                             sample=lambda batch, sampler, **_: seen.append(sampler.impose_last))
    imposed, mask = torch.zeros(1, 2, 220), torch.ones(1, 2, 220, dtype=torch.bool)
    module_window_sampler(module, impose_last_step=True)({}, imposed, mask, 0)
    with pytest.warns(DeprecationWarning, match="impose_known_last_step= is deprecated, use impose_last_step="):
        window_sampler = module_window_sampler(module, impose_known_last_step=True)
    window_sampler({}, imposed, mask, 0)
    module_window_sampler(module)({}, imposed, mask, 0)
    assert seen == [True, True, False]
