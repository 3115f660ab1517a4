"""Each package's ``__init__`` exports its public names (all resolvable) and names that moved say where they went;
the version is written once."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest

import mamihoi

SRC = Path(mamihoi.__file__).parent
PACKAGES = ["mamihoi", "mamihoi.adapters", "mamihoi.body", "mamihoi.format", "mamihoi.data", "mamihoi.models",
            "mamihoi.diffusion", "mamihoi.metrics", "mamihoi.viz", "mamihoi.analysis", "mamihoi.synthetic",
            "mamihoi.lightning", "mamihoi.pipeline"]


def _subpackages() -> set[str]:
    """``mamihoi.<name>`` of every public sub-package folder of the source tree."""
    return {f"mamihoi.{p.parent.name}" for p in SRC.glob("*/__init__.py") if not p.parent.name.startswith("_")}


def test_packages_lists_every_subpackage():
    assert set(PACKAGES) == {"mamihoi"} | _subpackages()


def test_the_top_level_docstring_names_every_package():
    named = set(re.findall(r":mod:`(mamihoi\.\w+)`", mamihoi.__doc__))
    assert named == _subpackages() | {"mamihoi.cli"}, sorted(named ^ (_subpackages() | {"mamihoi.cli"}))


def test_the_version_is_written_once():
    """pyproject.toml declares the version dynamic and setuptools resolves it to ``mamihoi.__version__``."""
    from setuptools.config.pyprojecttoml import read_configuration

    pyproject = SRC.parents[1] / "pyproject.toml"
    if not pyproject.is_file():
        pytest.skip("an installed mamihoi without its source tree")
    raw = read_configuration(pyproject, expand=False)["project"]
    assert "version" not in raw and "version" in raw["dynamic"], "pyproject.toml must not write the version"
    assert read_configuration(pyproject, expand=True)["project"]["version"] == mamihoi.__version__
    assert re.fullmatch(r"\d+(\.\d+)*((a|b|rc)\d+)?(\.post\d+)?(\.dev\d+)?", mamihoi.__version__)  # PEP 440


def test_the_backbone_building_blocks_are_the_defining_classes():
    """``TransformerBackbone`` / ``TransformerBlock`` are public (exported by mamihoi.models, documented under
    mamihoi.models.denoiser in docs/reference/models.md)."""
    from mamihoi import models
    from mamihoi.models import denoiser

    assert (models.TransformerBackbone, models.TransformerBlock) == (denoiser.TransformerBackbone,
                                                                     denoiser.TransformerBlock)
    assert "::: mamihoi.models.denoiser" in (SRC.parents[1] / "docs" / "reference" / "models.md").read_text()


@pytest.mark.parametrize("name", PACKAGES)
def test_every_exported_name_resolves(name):
    package = importlib.import_module(name)
    assert package.__all__, f"{name} exports nothing"
    missing = [attr for attr in package.__all__ if getattr(package, attr, None) is None]
    assert not missing, f"{name}.__all__ lists names it cannot give: {missing}"


def test_top_level_names_are_the_defining_objects():
    import mamihoi
    from mamihoi.adapters.gapa import GAPA
    from mamihoi.data.datamodule import HOIDataModule
    from mamihoi.lightning.module import HOIDiffusionModule

    assert (mamihoi.GAPA, mamihoi.HOIDataModule, mamihoi.HOIDiffusionModule) == (GAPA, HOIDataModule,
                                                                                 HOIDiffusionModule)
    assert set(mamihoi.__all__) <= set(dir(mamihoi))


def test_old_module_paths_are_the_new_modules():
    from mamihoi.data import batch, representation
    from mamihoi.format import batch as new_batch
    from mamihoi.format import representation as new_representation

    assert representation is new_representation and batch is new_batch


@pytest.mark.parametrize("statement, where", [
    ("from mamihoi.models import CLIPTextEncoder", "mamihoi.data.text_encoder"),
    ("from mamihoi.models import FeedForward", "mamihoi.models.denoiser"),
    ("import mamihoi.models.text_encoder", "mamihoi.data.text_encoder"),
    ("import mamihoi.data.synthetic", "mamihoi.synthetic"),
])
def test_moved_names_say_where_they_went(statement, where):
    with pytest.raises(ImportError, match=where.replace(".", r"\.")):
        exec(statement, {})


def test_unknown_names_are_attribute_errors():
    import mamihoi.data

    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        mamihoi.data.nope  # noqa: B018
