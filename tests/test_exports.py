"""Each package's ``__init__`` exports its public names (all resolvable) and names that moved say where they went."""

from __future__ import annotations

import importlib

import pytest

PACKAGES = ["mamihoi", "mamihoi.adapters", "mamihoi.body", "mamihoi.format", "mamihoi.data", "mamihoi.models",
            "mamihoi.diffusion", "mamihoi.metrics", "mamihoi.viz", "mamihoi.synthetic", "mamihoi.lightning",
            "mamihoi.analysis"]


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
