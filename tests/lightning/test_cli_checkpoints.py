"""`mamihoi validate|test|predict --ckpt_path`: the command line decides sampling and evaluation, the checkpoint the
architecture; no checkpoint, a bad checkpoint or a mistyped option gives a short error and leaves no folder."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
import yaml

from tests.lightning._lt_fixtures import tiny_config
from mamihoi.cli import main

CSV = {"class_path": "lightning.pytorch.loggers.CSVLogger", "init_args": {"save_dir": "RUN", "name": "logs"}}


@pytest.fixture(scope="module")
def trained(lt_root, tmp_path_factory) -> tuple[Path, Path]:
    """(config, last.ckpt) of a 2-step fit with a CSV logger, a last-checkpoint callback and a metrics writer."""
    folder = tmp_path_factory.mktemp("cli_ckpt")
    callbacks = [{"class_path": "lightning.pytorch.callbacks.ModelCheckpoint",
                  "init_args": {"save_last": True, "save_top_k": 0}},
                 {"class_path": "mamihoi.lightning.callbacks.MetricsWriter",
                  "init_args": {"output_dir": str(folder / "metrics")}}]
    logger = {**CSV, "init_args": {**CSV["init_args"], "save_dir": str(folder / "run")}}
    config = tiny_config(folder / "c.yaml", lt_root, trainer={"limit_val_batches": 0, "logger": logger,
                                                              "callbacks": callbacks})
    assert main(["fit", "--config", str(config)]) == 0
    return config, folder / "run" / "checkpoints" / "last.ckpt"


def _errors(capsys) -> list[str]:
    return [line for line in capsys.readouterr().err.splitlines() if line.strip()]


def test_checkpoint_goes_to_the_documented_folder_and_a_fresh_fit_does_not_mix_runs(trained, capsys) -> None:
    config, checkpoint = trained
    run = checkpoint.parents[1]
    assert checkpoint.is_file()  # <default_root_dir>/checkpoints/last.ckpt, not logs/version_0/checkpoints
    assert sorted(p.name for p in (run / "logs").iterdir()) == ["version_0"]
    assert (run / "logs" / "version_0" / "config.yaml").is_file()
    capsys.readouterr()
    assert main(["fit", "--config", str(config)]) == 2  # would write last-v1.ckpt beside the first run's
    err = _errors(capsys)
    assert "already holds last.ckpt" in err[0] and f"--ckpt_path {checkpoint}" in err[0] and len(err) <= 2
    assert sorted(p.name for p in (run / "logs").iterdir()) == ["version_0"]  # no stray version folder
    assert sorted(p.name for p in checkpoint.parent.iterdir()) == ["last.ckpt"]


def test_command_line_sampler_is_used_over_the_checkpoints(trained) -> None:
    """Steps 5 and 20 from one checkpoint (trained with a 3-step test sampler) give two tables, each recording
    its own steps in metrics.json and in the run's saved config."""
    config, checkpoint = trained
    stored = torch.load(checkpoint, weights_only=True)["hyper_parameters"]["test_sampler"]["init_args"]["steps"]
    assert stored == 3
    logs = checkpoint.parents[1] / "logs"
    tables = {}
    for steps in (5, 20):
        before = set(logs.iterdir())
        assert main(["test", "--config", str(config), "--ckpt_path", str(checkpoint),
                     "--model.test_sampler.init_args.steps", str(steps)]) == 0
        written = json.loads((config.parent / "metrics" / "metrics.json").read_text())
        assert written["settings"]["steps"] == steps and written["settings"]["sampler"] == "dpmpp"
        assert written["settings"]["ckpt_path"] == str(checkpoint)
        (version,) = set(logs.iterdir()) - before
        saved = yaml.safe_load((version / "config.yaml").read_text())
        assert saved["model"]["test_sampler"]["init_args"]["steps"] == steps
        assert f"({steps} steps)" in (config.parent / "metrics" / "metrics.md").read_text()
        tables[steps] = {k: v for k, v in written.items() if k.startswith("test/")}
    assert tables[5].keys() == tables[20].keys()
    assert tables[5]["test/Te_cm"] != tables[20]["test/Te_cm"]


def test_architecture_comes_from_the_checkpoint(trained) -> None:
    config, checkpoint = trained
    with pytest.warns(UserWarning, match=r"trained with denoiser\.backbone\.dim=32 \(config: 64\)"):
        code = main(["validate", "--config", str(config), "--ckpt_path", str(checkpoint),
                     "--model.denoiser.init_args.backbone.dim", "64", "--trainer.limit_val_batches", "1",
                     "--model.evaluation.sample_every_n_epochs", "0"])
    assert code == 0  # the weights loaded into the checkpoint's 32-wide denoiser
    newest = max((checkpoint.parents[1] / "logs").iterdir(), key=lambda p: int(p.name.split("_")[1]))
    saved = yaml.safe_load((newest / "config.yaml").read_text())["model"]["denoiser"]["init_args"]
    assert saved["backbone"]["dim"] == 32


@pytest.mark.parametrize("subcommand", ["validate", "test", "predict"])
def test_evaluating_without_a_checkpoint_is_refused(lt_root, tmp_path, capsys, subcommand) -> None:
    config = tiny_config(tmp_path / "c.yaml", lt_root)
    assert main([subcommand, "--config", str(config)]) == 2
    err = _errors(capsys)
    assert "no --ckpt_path" in err[0] and "--allow_untrained true" in err[0] and len(err) <= 2
    assert not (tmp_path / "run").exists()  # nothing written


def test_allow_untrained_runs_the_initialisation(lt_root, tmp_path) -> None:
    config = tiny_config(tmp_path / "c.yaml", lt_root)
    assert main(["test", "--config", str(config), "--allow_untrained", "true"]) == 0
    assert (tmp_path / "run" / "config.yaml").is_file()


def _bad_checkpoints(folder: Path, good: Path) -> dict[str, tuple[Path, str]]:
    folder.mkdir(exist_ok=True)
    (folder / "text.ckpt").write_text("this is not a checkpoint\n")
    (folder / "empty.ckpt").write_bytes(b"")
    (folder / "truncated.ckpt").write_bytes(good.read_bytes()[:2000])
    torch.save([1, 2, 3], folder / "list.ckpt")
    return {"missing": (folder / "nowhere.ckpt", "no such file"), "folder": (folder, "is a folder"),
            "text": (folder / "text.ckpt", "a text file"), "empty": (folder / "empty.ckpt", "empty"),
            "truncated": (folder / "truncated.ckpt", "not a readable PyTorch checkpoint"),
            "list": (folder / "list.ckpt", "holds a list, not a Lightning checkpoint")}


def test_a_bad_checkpoint_is_one_line_naming_the_file(trained, tmp_path, capsys) -> None:
    config, checkpoint = trained
    logs = checkpoint.parents[1] / "logs"
    before = set(logs.iterdir())
    for name, (path, reason) in _bad_checkpoints(tmp_path / "bad", checkpoint).items():
        assert main(["test", "--config", str(config), "--ckpt_path", str(path)]) == 2, name
        err = _errors(capsys)
        assert len(err) <= 2 and str(path) in err[0] and reason in err[0], (name, err)
    assert set(logs.iterdir()) == before


def test_a_run_that_fails_after_parsing_leaves_no_version_folder(trained) -> None:
    config, checkpoint = trained
    logs = checkpoint.parents[1] / "logs"
    before = set(logs.iterdir())
    with pytest.raises(ValueError, match="guidance_scale != 1 needs a model trained with condition dropout"):
        main(["test", "--config", str(config), "--ckpt_path", str(checkpoint),
              "--model.test_sampler.init_args.guidance_scale", "2"])
    assert set(logs.iterdir()) == before


@pytest.mark.parametrize(("args", "wanted"), [
    (["--model.objective.fk_wieght", "1"], "did you mean --model.objective.fk_weight?"),
    (["--trainer.max_step", "5"], "did you mean --trainer.max_steps?"),  # no prefix abbreviation
    (["--model.test_sampler.init_args.stepz", "5"], "did you mean model.test_sampler.init_args.steps?"),
    (["--model.evaluation.metric_protocol", "paperr"], "model.evaluation.metric_protocol"),
])
def test_argument_errors_are_short_with_suggestions(lt_root, tmp_path, capsys, args, wanted) -> None:
    config = tiny_config(tmp_path / "c.yaml", lt_root)
    assert main(["fit", "--config", str(config), *args]) == 2
    err = _errors(capsys)
    assert err[0].startswith("mamihoi fit: error: ") and wanted in err[0] and len(err) <= 2, err
    assert not (tmp_path / "run").exists()


def test_unknown_key_in_a_config_file_is_named_with_a_suggestion(lt_root, tmp_path, capsys) -> None:
    config = tiny_config(tmp_path / "c.yaml", lt_root, model={"objective": {"fk_wieght": 1.0}})
    assert main(["fit", "--config", str(config)]) == 2
    err = _errors(capsys)
    assert "'model.objective.fk_wieght'" in err[0] and "did you mean model.objective.fk_weight?" in err[0]
    assert len(err) <= 2


def _as_earlier_release(checkpoint: Path, folder: Path) -> Path:
    """The checkpoint as an earlier release wrote it: the module's, the denoiser's and the datamodule's
    hyperparameters as flat keywords."""
    from tests.lightning._lt_fixtures import LT_DENOISER, LT_WINDOW, earlier_data_hparams, earlier_module_hparams

    payload = torch.load(checkpoint, map_location="cpu", weights_only=True)
    payload["datamodule_hyper_parameters"] = earlier_data_hparams(payload["datamodule_hyper_parameters"])
    payload["hyper_parameters"] = earlier_module_hparams(payload["hyper_parameters"])
    payload["hyper_parameters"]["denoiser"]["init_args"] = {
        **LT_DENOISER, "max_frames": LT_WINDOW, "use_kha": True, "use_gapa": True, "cond_mask_input": False}
    path = folder / "earlier.ckpt"
    torch.save(payload, path)
    return path


def test_a_checkpoint_of_the_earlier_flat_release_loads(trained, tmp_path) -> None:
    from mamihoi.lightning import HOIDiffusionModule

    config, checkpoint = trained
    earlier = _as_earlier_release(checkpoint, tmp_path)
    today, loaded = (HOIDiffusionModule.load_from_checkpoint(p, map_location="cpu") for p in (checkpoint, earlier))
    assert loaded.denoiser.hparams == today.denoiser.hparams and loaded.options == today.options
    assert loaded.denoiser.hparams["backbone"]["dim"] == 32 and loaded.denoiser.hparams["gapa"]["heads"] == 2
    for key, value in today.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], value), key
    # and on the command line: the architecture comes from the upgraded stored config
    assert main(["validate", "--config", str(config), "--ckpt_path", str(earlier), "--trainer.limit_val_batches",
                 "1", "--model.evaluation.sample_every_n_epochs", "0",
                 "--trainer.default_root_dir", str(tmp_path / "v")]) == 0
