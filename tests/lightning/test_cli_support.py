"""The mechanics of the command line (mamihoi.lightning._cli_support): error lines, suggestions, architecture
comparison, stray-folder removal; and that every config's documented checkpoint path is where it writes."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from mamihoi.lightning._cli_support import (
    architecture_differences, architecture_settings, remove_stray_folder, short_error, suggest,
)

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


class _Parser:
    _option_string_actions = {"--model.fk_weight": None, "--model.contact_weight": None,
                              "--trainer.max_steps": None, "--trainer.max_epochs": None, "-h": None}


def test_suggestions_for_a_typo_a_prefix_and_a_config_key() -> None:
    assert suggest("--trainer.max_step", _Parser._option_string_actions) == "--trainer.max_steps"
    assert suggest("--completely.else", _Parser._option_string_actions) is None
    line = short_error("unrecognized arguments: --model.fk_wieght 1", _Parser())
    assert line == "unrecognized arguments: --model.fk_wieght 1; did you mean --model.fk_weight?"
    line = short_error("Group 'model' does not accept option 'fk_wieght'", _Parser())
    assert "'model.fk_wieght'" in line and line.endswith("did you mean model.fk_weight?")
    assert short_error("unrecognized arguments: --zzz 1", _Parser()) == "unrecognized arguments: --zzz 1"


def test_a_nested_class_option_is_suggested_from_the_class_signature() -> None:
    message = ('Parser key "model.test_sampler":\n  Does not validate against any of the Union subtypes\n'
               "  Errors:\n    - Problem with given class_path 'mamihoi.diffusion.DiffusionSampler':\n"
               "        Option 'stepz' is not accepted\n    - Expected a <class 'NoneType'>\n")
    line = short_error(message, _Parser())
    assert "\n" not in line and "DiffusionSampler has no option 'stepz'" in line
    assert line.endswith("did you mean model.test_sampler.init_args.steps?")


def test_long_messages_become_one_bounded_line() -> None:
    line = short_error("first\n   second\n" + "x" * 1000, _Parser())
    assert "\n" not in line and line.startswith("first second") and len(line) <= 400


def test_architecture_differences_name_the_keys_and_skip_the_linked_ones() -> None:
    def denoiser(dim: int, max_frames: int | None = None, gapa: dict | None = None) -> dict:
        backbone = {"dim": dim, "depth": 1, **({} if max_frames is None else {"max_frames": max_frames})}
        return {"class_path": "a.B", "init_args": {"backbone": backbone, "gapa": gapa}}

    def objective(steps: int, fk_weight: float = 0.5) -> dict:
        return {"num_train_timesteps": steps, "fk_weight": fk_weight}

    stored = {"denoiser": denoiser(32, 32, {"heads": 2}), "objective": objective(1000), "test_sampler": {"steps": 3}}
    same = {"denoiser": denoiser(32, 120, {"heads": 2}), "objective": objective(1000, 0.1),
            "test_sampler": {"steps": 50}}
    # samplers and loss weights are not architecture; backbone.max_frames is linked to the data
    assert architecture_differences(stored, same) == []
    assert architecture_settings(stored) == {"denoiser": stored["denoiser"], "objective": {"num_train_timesteps": 1000}}
    other = {**same, "denoiser": denoiser(64, gapa={"heads": 2}), "objective": objective(500)}
    assert architecture_differences(stored, other) == ["denoiser.backbone.dim=32 (config: 64)",
                                                       "objective.num_train_timesteps=1000 (config: 500)"]
    assert architecture_differences(stored, {**same, "denoiser": denoiser(32, 32)}) == [
        "denoiser.gapa={'heads': 2} (config: None)"]  # an adapter the config leaves out
    assert architecture_differences(stored, {**same, "denoiser": {"class_path": "c.D"}}) == [
        "denoiser=a.B (config: c.D)"]


def test_only_a_config_only_folder_is_removed(tmp_path) -> None:
    stray = tmp_path / "version_3"
    stray.mkdir()
    (stray / "config.yaml").write_text("a: 1")
    (stray / "hparams.yaml").write_text("b: 2")
    assert remove_stray_folder(stray) and not stray.exists()
    kept = tmp_path / "version_4"
    (kept / "sub").mkdir(parents=True)
    (kept / "config.yaml").write_text("a: 1")
    (kept / "sub" / "metrics.csv").write_text("step,loss\n")
    assert not remove_stray_folder(kept) and (kept / "sub" / "metrics.csv").is_file()
    assert not remove_stray_folder(tmp_path / "absent")


@pytest.mark.parametrize("name", sorted(p.name for p in CONFIGS.glob("*.yaml")))
def test_documented_checkpoint_paths_are_where_the_config_writes(name) -> None:
    """Each `--ckpt_path` in a config's header is <trainer.default_root_dir>/checkpoints/last.ckpt, the folder the
    CLI gives a ModelCheckpoint without a dirpath, and the config saves `last`."""
    text = (CONFIGS / name).read_text()
    header = "\n".join(line for line in text.splitlines() if line.startswith("#"))
    base, overlay = yaml.safe_load((CONFIGS / "base.yaml").read_text()), yaml.safe_load(text)
    config = {"trainer": {**base["trainer"], **overlay.get("trainer", {})}}  # an overlay's keys replace base's
    documented = set(re.findall(r"--ckpt_path (\S+)", header))
    if not documented:
        pytest.skip(f"{name} documents no checkpoint path")
    root = config["trainer"]["default_root_dir"]
    assert documented == {f"{root}/checkpoints/last.ckpt"}
    checkpoints = [c["init_args"] for c in config["trainer"]["callbacks"]
                   if c["class_path"].endswith("ModelCheckpoint")]
    assert checkpoints and all(c.get("save_last") and "dirpath" not in c for c in checkpoints)
