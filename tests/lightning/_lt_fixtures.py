"""Shared test material of the Lightning / CLI / config tests: a tiny synthetic dataset with its caches built,
a tiny CLIP architecture, tiny model sizes and config-file writers.

The dataset is generated once per test session (under pytest's base temp folder) and reused by every test
folder that imports this module (``tests/lightning``, ``tests/configs``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import yaml

LT_CLIP = "mamihoi-lt-tiny-clip"
#: frames per window of the tiny dataset (short windows so that a step takes milliseconds)
LT_WINDOW = 32
#: datamodule arguments of the tiny dataset (option groups as YAML gives them)
LT_DATA: dict[str, Any] = {
    "windows": {"length": LT_WINDOW, "stride": 16, "min_length": 16, "waypoint_frames": [8, 16, 24]},
    "text": {"model_name": LT_CLIP}, "bps": {"workers": 1}, "sdf": {"grid_dim": 16}, "batch_size": 4,
}
#: MaMiHOI sizes of a ~100k-parameter denoiser (BPS 1024 points and 512-d text as the data provide)
LT_DENOISER: dict[str, Any] = {
    "dim": 32, "depth": 1, "heads": 2, "dim_head": 16, "ff_dim": 32, "dropout": 0.1, "bps_hidden": 32,
    "bps_code_dim": 16, "time_sinusoid_dim": 16, "time_hidden_dim": 32, "gapa_geometry_dim": 16, "gapa_heads": 2,
    "gapa_dim_head": 8, "gapa_psi_hidden": 8, "dense_hidden_dim": 16,
}
FAST_SAMPLER = {"class_path": "mamihoi.diffusion.DiffusionSampler", "init_args": {"sampler": "dpmpp", "steps": 3}}


def register_tiny_clip(folder: Path) -> str:
    """Register a 1-layer, width-32 open_clip architecture (512-d output) in this process; returns its name."""
    import open_clip

    path = folder / f"{LT_CLIP}.json"
    if not path.exists():
        folder.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({
            "embed_dim": 512,
            "vision_cfg": {"image_size": 32, "layers": 1, "width": 32, "head_width": 16, "patch_size": 16},
            "text_cfg": {"context_length": 32, "vocab_size": 49408, "width": 32, "heads": 2, "layers": 1},
        }))
    open_clip.add_model_config(path)
    return LT_CLIP


def shared_dataset(tmp_path_factory) -> Path:
    """Root of 8 synthetic sequences (4 train, 4 test) with every cache built."""
    base = tmp_path_factory.getbasetemp() / "lt_shared"
    root = base / "synthetic"
    register_tiny_clip(base / "clip")
    if not (base / "ready").exists():
        from mamihoi.data.datamodule import HOIDataModule
        from mamihoi.synthetic import generate_dataset

        generate_dataset(root, num_sequences=8, seed=3, sdf_grid_dim=16, test_fraction=0.5, overwrite=True)
        HOIDataModule(root, **LT_DATA).prepare_data()
        (base / "ready").write_text("ok")
    return root


def datamodule(root: Path, **overrides: Any):
    from mamihoi.data.datamodule import HOIDataModule

    return HOIDataModule(str(root), **with_data(overrides))


def with_data(overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """:data:`LT_DATA` with ``overrides``; a group's mapping is merged into the tiny one (``bps={"frame": ...}``)."""
    overrides = overrides or {}
    return {**LT_DATA, **overrides, **{k: {**LT_DATA[k], **v} for k, v in overrides.items()
                                       if isinstance(v, dict) and isinstance(LT_DATA.get(k), dict)}}


def earlier_data_hparams(grouped: dict[str, Any]) -> dict[str, Any]:
    """Grouped ``datamodule_hyper_parameters`` as the earlier flat release saved them (``text_normalize`` None)."""
    from mamihoi.data.options import FLAT_NAMES, GROUPS

    flat = {key: grouped[group][field] for key, (group, field) in FLAT_NAMES.items() if key != "text_normalize"}
    return {**{k: v for k, v in grouped.items() if k not in GROUPS}, **flat, "text_normalize": None}


def earlier_module_hparams(grouped: dict[str, Any]) -> dict[str, Any]:
    """Grouped ``HOIDiffusionModule`` hyperparameters as the flat release saved them, written out by hand (not
    from ``FLAT_NAMES``): every option at the top level, the guidance names a list or None."""
    out = {k: v for k, v in grouped.items() if k not in ("objective", "guidance", "evaluation")}
    out.update(grouped["objective"])
    out.update(grouped["evaluation"])
    guidance = grouped["guidance"]
    out.update({"guidance": list(guidance["names"]) or None, "release_guidance": guidance["release"],
                "guidance_step_size": guidance["step_size"], "guidance_iterations": guidance["iterations"],
                "inpaint_conditions": guidance["inpaint_conditions"]})
    return out


def tiny_denoiser(variant: str = "full", **overrides: Any):
    from mamihoi.models import MaMiHOI

    return MaMiHOI.paper(variant, **{**LT_DENOISER, "max_frames": LT_WINDOW, **overrides})


def tiny_config(path: Path, root: Path, *, variant: str = "full", trainer: dict | None = None,
                model: dict | None = None, data: dict | None = None) -> Path:
    """Write a CLI config of the tiny model on the tiny dataset (CPU, no logger, EMA on)."""
    from mamihoi.models import PAPER_VARIANTS
    from mamihoi.models.options import group_dicts, groups_from_flat

    config = {
        "seed_everything": 0,
        "trainer": {
            "accelerator": "cpu", "devices": 1, "max_steps": 2, "logger": False, "enable_progress_bar": False,
            "enable_model_summary": False, "default_root_dir": str(path.parent / "run"),
            "callbacks": [{"class_path": "lightning.pytorch.callbacks.EMAWeightAveraging",
                           "init_args": {"decay": 0.9, "use_buffers": False}}],
            **(trainer or {}),
        },
        "model": {
            "denoiser": {"class_path": "mamihoi.models.MaMiHOI",
                         "init_args": group_dicts(groups_from_flat(LT_DENOISER, PAPER_VARIANTS[variant]))},
            "val_sampler": FAST_SAMPLER, "test_sampler": FAST_SAMPLER,
            **{**(model or {}), "evaluation": {"sample_every_n_epochs": 1, **(model or {}).get("evaluation", {})}},
        },
        "data": {"root": str(root), **with_data(data)},
    }
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path
