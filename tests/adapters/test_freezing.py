"""freeze_base: the model's own parameters frozen, adapters (composed or hooked) left trainable."""

from __future__ import annotations

import pytest
import torch

from tests.adapters._adapter_dits import trained_dit
from mamihoi.adapters import GAPA, KHA, freeze_base

HINT_DIM, GEO_DIM = 6, 9


def test_freeze_base_keeps_composed_adapters_trainable() -> None:
    model = trained_dit("adaln")
    model.kha = KHA.from_blocks(model.blocks, hint_dim=HINT_DIM)
    model.gapa = GAPA(32, GEO_DIM)
    extra = model.final
    frozen = freeze_base(model, keep=[extra])
    trainable = {name for name, p in model.named_parameters() if p.requires_grad}
    assert trainable and all(n.startswith(("kha.", "gapa.", "final.")) for n in trainable)
    assert frozen == sum(p.numel() for n, p in model.named_parameters() if n not in trainable)
    with pytest.raises(TypeError, match="keep"):
        freeze_base(model, keep=[torch.zeros(1)])
