"""``mamihoi generate``'s argument parser: values that start with a minus sign are values, as the help writes them."""

from __future__ import annotations

import pytest

from mamihoi.pipeline.cli import build_parser, example_path

# every option of `mamihoi generate` that takes a number or comma-separated numbers, with a negative value
NEGATIVE = [("--start", "-0.6,0,0"), ("--start", "-0.6,-1.2"), ("--start", "-.5,0,-90"),
            ("--object_pose", "-1,-2,-30"), ("--object_pose", "-1.5 0.5"), ("--object_scale", "-1e-3"),
            ("--seed", "-3"), ("--guidance", "-0.5"), ("--frames", "-1"), ("--overlap", "-2"), ("--steps", "-4")]


@pytest.mark.parametrize(("option", "value"), NEGATIVE)
def test_negative_values_parse_as_written(option, value) -> None:
    args = build_parser().parse_args([option, value, "--text", "push"])
    parsed = getattr(args, option[2:])
    assert str(parsed) == value or parsed == float(value), (option, value, parsed)


def test_the_equals_form_and_other_options_are_unchanged() -> None:
    args = build_parser().parse_args(["--start=-0.6,0,0", "--object_pose", "-1,2", "--no_gif", "--text", "a",
                                      "--overwrite"])
    assert (args.start, args.object_pose, args.no_gif, args.overwrite) == ("-0.6,0,0", "-1,2", True, True)
    with pytest.raises(SystemExit):  # an unknown option is still one, not a value
        build_parser().parse_args(["--start", "--frames", "3"])


def test_through_the_mamihoi_command(capsys) -> None:
    from mamihoi.cli import main

    assert main(["generate", "--start", "-0.6,0,0", "--object_pose", "-1,-2,-30", "--print_example", "json"]) == 0
    assert capsys.readouterr().out == example_path("json").read_text()
    assert main(["generate", "--start", "-0.6,0,0", "--object_pose", "-1,-2"]) == 2  # parsed; then what is missing
    assert capsys.readouterr().err == ("mamihoi generate: error: missing --ckpt_path, --text, --object, --out "
                                       "(see `mamihoi generate --help`)\n")
