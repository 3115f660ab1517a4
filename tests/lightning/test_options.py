"""HOIDiffusionModule's option groups (mamihoi.lightning.options): YAML groups and the earlier flat keywords build
the same module, flat keywords warn and may not be mixed with their group, defaults are declared once, and
checkpoints whose hyperparameters are flat (every checkpoint written before the groups) load."""

from __future__ import annotations

import inspect
from dataclasses import asdict

import lightning as L
import pytest
import torch

from tests.lightning._lt_fixtures import FAST_SAMPLER, datamodule, earlier_module_hparams, tiny_config, tiny_denoiser
from mamihoi.diffusion import (
    DiffusionObjective, DiffusionSampler, GuidanceOptions, ObjectiveOptions, ReconstructionGuidance,
)
from mamihoi.lightning import EvaluationOptions, HOIDiffusionModule
from mamihoi.lightning._support import step_seed
from mamihoi.lightning.options import upgrade_hparams

#: one non-default value for every option of every group, in the earlier flat keywords (written out by hand,
#: not from FLAT_NAMES, so a wrong entry there shows)
FLAT = {
    "contact_weight": 0.7, "fk_weight": 0.25, "object_points_weight": 2.0, "text_dropout": 0.1,
    "geometry_dropout": 0.2, "waypoint_dropout": 0.3, "num_train_timesteps": 500,
    "guidance": ["feet_on_floor", "hand_contact"], "release_guidance": True, "guidance_step_size": 0.05,
    "guidance_iterations": 3, "inpaint_conditions": True,
    "sample_every_n_epochs": 2, "val_sample_batches": 3, "sample_seed": 11, "sampling_progress": False,
    "metric_protocol": "reference", "waypoint_frames": (8, 16, 24),
}
#: the same settings as the option groups, as YAML states them
GROUPED = {
    "objective": {"contact_weight": 0.7, "fk_weight": 0.25, "object_points_weight": 2.0, "text_dropout": 0.1,
                  "geometry_dropout": 0.2, "waypoint_dropout": 0.3, "num_train_timesteps": 500},
    "guidance": {"names": ["feet_on_floor", "hand_contact"], "release": True, "step_size": 0.05, "iterations": 3,
                 "inpaint_conditions": True},
    "evaluation": {"sample_every_n_epochs": 2, "val_sample_batches": 3, "sample_seed": 11,
                   "sampling_progress": False, "metric_protocol": "reference"},  # waypoint_frames: linked from data
}
SAMPLER_500 = {**FAST_SAMPLER, "init_args": {**FAST_SAMPLER["init_args"], "num_train_timesteps": 500}}


def _settings(module: HOIDiffusionModule) -> dict:
    """What the module trains and samples with, as plain values."""
    objective = module.objective
    return {"options": {name: asdict(group) for name, group in module.options.items()},
            "loss": (objective.contact_weight, objective.fk_weight, objective.object_points_weight,
                     objective.dropout, objective.num_train_timesteps, objective.cfg_groups),
            "sampling": module.sampling_settings("test"), "seed": module._seed("test", 2)}


def test_yaml_groups_through_the_cli_build_the_module_the_flat_keywords_build(lt_root, tmp_path) -> None:
    from mamihoi.lightning.cli import cli_main

    config = tiny_config(tmp_path / "c.yaml", lt_root, model={
        **GROUPED, "val_sampler": SAMPLER_500, "test_sampler": SAMPLER_500})
    cli = cli_main(["--config", str(config)], run=False)
    sampler = DiffusionSampler(sampler="dpmpp", steps=3, num_train_timesteps=500)
    with pytest.warns(DeprecationWarning):
        flat = HOIDiffusionModule(tiny_denoiser(), val_sampler=sampler, test_sampler=sampler, **FLAT)
    assert _settings(cli.model) == _settings(flat)
    assert cli.model.options["guidance"].names == ("feet_on_floor", "hand_contact")
    assert cli.model.options["evaluation"].waypoint_frames == (8, 16, 24)  # the link from data.windows
    assert cli.model.hparams["objective"] == flat.hparams["objective"] == GROUPED["objective"]


@pytest.mark.parametrize(("flat", "message"), [
    ({"fk_weight": 0.2}, r"HOIDiffusionModule\(fk_weight=\.\.\.\) is deprecated: use objective=ObjectiveOptions\("
                         r"fk_weight=\.\.\.\)"),
    ({"guidance": ["hand_contact"]}, r"HOIDiffusionModule\(guidance=\.\.\.\) is deprecated: use guidance="
                                     r"GuidanceOptions\(names=\.\.\.\)"),
    ({"release_guidance": True}, r"use guidance=GuidanceOptions\(release=\.\.\.\)"),
    ({"sample_seed": 3, "metric_protocol": "reference"},
     r"metric_protocol=\.\.\.\) is deprecated: use evaluation=EvaluationOptions\(metric_protocol=\.\.\.\); "
     r"HOIDiffusionModule\(sample_seed=\.\.\.\) is deprecated: use evaluation=EvaluationOptions\(sample_seed"),
])
def test_flat_keywords_warn_naming_the_new_place(flat, message) -> None:
    with pytest.warns(DeprecationWarning, match=message):
        module = HOIDiffusionModule(tiny_denoiser(), **flat)
    group = {"fk_weight": "objective", "guidance": "guidance", "release_guidance": "guidance",
             "sample_seed": "evaluation", "metric_protocol": "evaluation"}
    field = {"guidance": "names", "release_guidance": "release"}
    for key, value in flat.items():
        got = getattr(module.options[group[key]], field.get(key, key))
        assert got == (tuple(value) if isinstance(value, list) else value), key


def test_a_flat_keyword_with_its_group_is_a_one_line_error() -> None:
    with pytest.raises(ValueError, match=r"^HOIDiffusionModule: fk_weight= and objective= both given; set "
                                         r"objective=ObjectiveOptions\(fk_weight=\.\.\.\) alone$"):
        HOIDiffusionModule(tiny_denoiser(), objective=ObjectiveOptions(contact_weight=2.0), fk_weight=0.1)
    with pytest.raises(ValueError, match="release_guidance= and guidance= both given"):
        HOIDiffusionModule(tiny_denoiser(), guidance=GuidanceOptions(names=("hand_contact",)),
                           release_guidance=True)
    with pytest.raises(TypeError, match=r"unknown keyword\(s\) \['fk_wieght'\]"):
        HOIDiffusionModule(tiny_denoiser(), fk_wieght=0.1)
    # a flat keyword of one group with another group given is fine
    with pytest.warns(DeprecationWarning):
        module = HOIDiffusionModule(tiny_denoiser(), objective=ObjectiveOptions(contact_weight=2.0), sample_seed=5)
    assert (module.objective.contact_weight, module.sample_seed) == (2.0, 5)


def test_the_defaults_are_declared_once() -> None:
    """DiffusionObjective's and ReconstructionGuidance's keyword defaults are the option groups' defaults, and a
    module built without options uses the groups' defaults."""
    objective = inspect.signature(DiffusionObjective).parameters
    for name, value in asdict(ObjectiveOptions()).items():
        assert objective[name].default == value, name
    assert DiffusionObjective().options == ObjectiveOptions()
    guidance = inspect.signature(ReconstructionGuidance).parameters
    assert (guidance["step_size"].default, guidance["num_iterations"].default) == (
        GuidanceOptions().step_size, GuidanceOptions().iterations)
    module = HOIDiffusionModule(tiny_denoiser())
    assert module.options == {"objective": ObjectiveOptions(), "guidance": GuidanceOptions(),
                              "evaluation": EvaluationOptions()}
    assert module.objective.options == ObjectiveOptions()


def test_the_sample_seed_and_options_are_set_in_one_place() -> None:
    module = HOIDiffusionModule(tiny_denoiser())
    metrics = module.test_metrics
    module.sample_seed = 7
    assert module.options["evaluation"].sample_seed == 7 == module.hparams["evaluation"]["sample_seed"]
    assert module._seed("test", 4) == step_seed(7, 2, 0, 4, 0)  # seed, stage "test", epoch 0, batch 4, rank 0
    assert module.test_metrics is metrics and metrics["penetration"].reduction == "paper"  # the seed: no change
    module.set_options(evaluation={"metric_protocol": "reference"})  # the metrics follow the protocol
    assert module.test_metrics["penetration"].reduction == "reference" == module.val_metrics["penetration"].reduction
    # joints only (no body meshes): the reference protocol with D_hand asked for from the hands, explicitly
    interaction = module.test_metrics["interaction"]
    assert (interaction.contact_definition, interaction.dhand_definition) == ("reference", "hand")
    module.set_options(guidance={"release": True})
    assert module.options["guidance"] == GuidanceOptions(release=True) and module.hparams["guidance"]["release"]
    with pytest.raises(ValueError, match="'objective' cannot change after construction"):
        module.set_options(objective={"fk_weight": 0.1})
    module.hparams.sample_seed = 8  # how earlier releases' callers set it: now an error, not silently ignored
    with pytest.raises(RuntimeError, match="module.sample_seed = k"):
        module._seed("test", 4)


def test_a_checkpoint_with_flat_hparams_loads_with_the_same_settings(lt_root, tmp_path) -> None:
    dm = datamodule(lt_root)
    module = HOIDiffusionModule(tiny_denoiser(), val_sampler=DiffusionSampler(sampler="dpmpp", steps=2),
                                guidance=GuidanceOptions(names=("feet_on_floor",), step_size=0.04),
                                objective=ObjectiveOptions(fk_weight=0.3, text_dropout=0.1),
                                evaluation=EvaluationOptions(sample_every_n_epochs=0, sample_seed=9,
                                                             waypoint_frames=(8, 16, 24)))
    trainer = L.Trainer(accelerator="cpu", max_steps=1, logger=False, enable_progress_bar=False,
                        enable_model_summary=False, enable_checkpointing=False, limit_val_batches=0,
                        default_root_dir=str(tmp_path))
    trainer.fit(module, dm)
    grouped_path, flat_path = tmp_path / "grouped.ckpt", tmp_path / "flat.ckpt"
    trainer.save_checkpoint(grouped_path)
    payload = torch.load(grouped_path, map_location="cpu", weights_only=True)
    payload["hyper_parameters"] = earlier_module_hparams(payload["hyper_parameters"])
    assert "objective" not in payload["hyper_parameters"] and payload["hyper_parameters"]["fk_weight"] == 0.3
    torch.save(payload, flat_path)
    grouped, flat = (HOIDiffusionModule.load_from_checkpoint(p, map_location="cpu") for p in (grouped_path, flat_path))
    assert flat.options == grouped.options == module.options
    assert dict(flat.hparams) == dict(grouped.hparams)
    assert flat.val_sampler.options == module.val_sampler.options
    for key, value in grouped.state_dict().items():
        assert torch.equal(flat.state_dict()[key], value), key
    batch = next(iter(dm.test_dataloader()))
    sampler = DiffusionSampler(sampler="dpmpp", steps=2)
    torch.testing.assert_close(flat.sample(batch, sampler, guided=True), grouped.sample(batch, sampler, guided=True),
                               rtol=0, atol=0)


def test_upgrade_hparams_reads_the_flat_form_and_leaves_the_grouped_one() -> None:
    stored = {"_instantiator": "lightning.pytorch.cli.instantiate_module", "denoiser": None, "guidance": None,
              "release_guidance": False, "sample_seed": 4, "waypoint_frames": [29, 59, 89], "fk_weight": 0.5,
              "train_only_adapters": False}
    upgraded = upgrade_hparams(stored)
    assert upgraded["guidance"] == {**asdict(GuidanceOptions()), "names": []}
    assert upgraded["evaluation"] == {**asdict(EvaluationOptions()), "sample_seed": 4, "waypoint_frames": [29, 59, 89]}
    assert upgraded["objective"] == asdict(ObjectiveOptions())
    assert {k: upgraded[k] for k in ("_instantiator", "denoiser", "train_only_adapters")} == {
        "_instantiator": "lightning.pytorch.cli.instantiate_module", "denoiser": None, "train_only_adapters": False}
    assert "sample_seed" not in upgraded and "fk_weight" not in upgraded
    assert upgrade_hparams(upgraded) == upgraded
