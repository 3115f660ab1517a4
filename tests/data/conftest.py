"""Fixtures shared by the data tests. Each helper only adds fixtures here, prefixed with its part's name."""

from __future__ import annotations

import pytest

from tests.data._fullbody_fake import write_fake_dataset


@pytest.fixture
def fb_dataset(tmp_path):
    """(root, records) of a small fake FullBodyManipulation folder: 2 train subjects x 2 objects x 2 lengths
    (150 and 95 frames) + 1 test subject, plus one skipped 'vacuum' record."""
    root = tmp_path / "fullbody"
    records = write_fake_dataset(root)
    return root, records


FB_TINY_CLIP = "mamihoi-test-tiny-clip"


@pytest.fixture(scope="session")
def fb_tiny_clip(tmp_path_factory) -> str:
    """Name of a tiny open_clip architecture (1 text layer, width 32, 512-d output) registered for the tests."""
    import json

    import open_clip

    path = tmp_path_factory.mktemp("fb_clip") / f"{FB_TINY_CLIP}.json"
    path.write_text(json.dumps({
        "embed_dim": 512,
        "vision_cfg": {"image_size": 32, "layers": 1, "width": 32, "head_width": 16, "patch_size": 16},
        "text_cfg": {"context_length": 32, "vocab_size": 49408, "width": 32, "heads": 2, "layers": 1},
    }))
    open_clip.add_model_config(path)
    return FB_TINY_CLIP
