"""The offline demo: trains exactly the requested steps, reports them, prints progress, and is deterministic."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
import yaml

from tests.lightning._lt_fixtures import FAST_SAMPLER, LT_DATA, LT_DENOISER
from mamihoi.lightning.demo import find_demo_config, remaining_seconds, run_demo
from mamihoi.models.options import group_dicts, groups_from_flat


def _tiny_demo_config(path: Path) -> Path:
    """The shipped demo.yaml (its callbacks, logger, optimizer) with the tiny model, sampler and windows."""
    config = yaml.safe_load(find_demo_config().read_text())
    config["trainer"]["enable_progress_bar"] = False
    config["trainer"]["enable_model_summary"] = False
    config["model"]["denoiser"]["init_args"] = group_dicts(groups_from_flat(LT_DENOISER))
    config["model"]["test_sampler"] = FAST_SAMPLER
    config["data"] = {**config["data"], **LT_DATA, "batch_size": 2, "eval_batch_size": 2}  # tiny groups replace the demo's
    # still an overlay on the shipped base.yaml, which lies beside it as beside the shipped demo.yaml
    shutil.copyfile(find_demo_config().parent / "base.yaml", path.parent / "base.yaml")
    path.write_text("# Overlay on base.yaml: the demo with tiny sizes\n" + yaml.safe_dump(config, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def two_runs(lt_root, tmp_path_factory):
    base = tmp_path_factory.mktemp("demo")
    config = _tiny_demo_config(base / "tiny_demo.yaml")
    return [(run_demo(base / name, config=config, steps=5, previews=0, seed=1, data_root=lt_root), base / name)
            for name in ("a", "b")]


def test_demo_trains_exactly_the_requested_steps(two_runs) -> None:
    report, output = two_runs[0]
    checkpoint = torch.load(output / "run" / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    assert checkpoint["global_step"] == report["train_steps"] == report["requested_steps"] == 5
    assert json.loads((output / "metrics.json").read_text())["train_steps"] == 5
    assert "trained 5 steps (seed 1, " in (output / "metrics.md").read_text()  # no "stopped by the cap" note


def test_demo_is_deterministic_given_the_seed(two_runs) -> None:
    (first, _), (second, _) = two_runs
    assert first["rows"]["trained"] == second["rows"]["trained"]
    assert first["rows"]["untrained"] == second["rows"]["untrained"]
    assert first["rows"]["trained"] != first["rows"]["untrained"]  # the 5 steps did change the model


def test_demo_prints_progress_with_an_eta(lt_root, tmp_path, capsys) -> None:
    config = _tiny_demo_config(tmp_path / "tiny_demo.yaml")
    run_demo(tmp_path / "out", config=config, steps=10, previews=0, data_root=lt_root)
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("[demo] train: step")]
    assert [line.split()[3] for line in lines] == [f"{k}/10" for k in range(1, 11)]  # every 10 %
    assert lines[0].endswith("of training left") and "(100 %)" in lines[-1]
    assert lines[-1].endswith("about 0 s of training left") and " steps/s, " in lines[0]


def test_the_time_left_follows_the_current_step_rate() -> None:
    """2 steps/s for 600 steps, then 0.5 steps/s (another job took the cores): the estimate is the time the 600
    steps left take at the rate of now (1200 s), not at the average since the start (0.8 steps/s: 750 s)."""
    marks = [(0, 0.0), (120, 60.0), (600, 300.0), (720, 540.0)]
    rate, left = remaining_seconds(marks, 1200)
    assert rate == pytest.approx(0.5) and left == pytest.approx(480 / 0.5)
    assert remaining_seconds(marks[:3], 1200) == pytest.approx((2.0, 300.0))  # steady: the plain average
    assert remaining_seconds([(0, 0.0), (1200, 10.0)], 1200)[1] == 0.0
    with pytest.raises(ValueError, match="at least two"):
        remaining_seconds([(0, 0.0)], 1200)


def test_the_first_progress_line_comes_early() -> None:
    from mamihoi.lightning.demo import _progress_callback

    assert _progress_callback(1200).marks[:3] == [24, 120, 240]  # 2 %, then every 10 %
    assert _progress_callback(10).marks == list(range(1, 11))


@pytest.mark.parametrize(("kwargs", "message"), [({"steps": 0}, "steps must be a positive"),
                                                  ({"max_minutes": 0}, "max_minutes must be positive")])
def test_demo_rejects_bad_budgets(kwargs, message, tmp_path) -> None:
    with pytest.raises(ValueError, match=message):
        run_demo(tmp_path, config=find_demo_config(), **kwargs)


def test_the_optional_wall_time_cap_stops_early_and_says_so(lt_root, tmp_path) -> None:
    config = _tiny_demo_config(tmp_path / "tiny_demo.yaml")
    report = run_demo(tmp_path / "out", config=config, steps=10_000, max_minutes=0.01, previews=0, data_root=lt_root)
    assert 0 < report["train_steps"] < 10_000 and report["max_minutes"] == 0.01
    assert f"trained {report['train_steps']} steps of 10000 requested, stopped by the 0.01-minute cap" in (
        tmp_path / "out" / "metrics.md").read_text()
