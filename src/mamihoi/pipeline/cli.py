"""``mamihoi generate``: generate interactions with a trained checkpoint and write them to a folder.

    mamihoi generate --ckpt_path last.ckpt --text "a person pushes the chair" --object chair.obj \\
        --waypoints path.json --frames 120 --out outputs/chair

``--frames`` longer than the model's window generates overlapping windows along the waypoint path; ``--viewer``
also writes each sample's interactive viewer page ``{name}.html`` (off by default: about 1 MB per sample, and it
needs ``pip install 'mamihoi[viewer]'``); ``mamihoi view OUT`` opens the folder in the browser either way.
Waypoints are a JSON or CSV file of ``frame, x, y`` rows (examples ship in ``mamihoi/pipeline/examples/``:
``mamihoi generate --print_example json``). Errors are one line on stderr (exit code 2); warnings (a mesh unit
guessed, a path too fast to walk) one line each. Nothing is written unless the whole generation succeeds.
"""

from __future__ import annotations

import argparse
import re
import sys
import warnings
from collections.abc import Sequence
from importlib import resources
from pathlib import Path

__all__ = ["main", "build_parser", "example_path"]


def example_path(kind: str = "json") -> Path:
    """The shipped example waypoints file (``"json"`` or ``"csv"``)."""
    return Path(str(resources.files("mamihoi.pipeline") / "examples" / f"waypoints.{kind}"))


#: a value that starts with a minus sign and a digit or point: ``-0.6,0,0``, ``-1.5 2``, ``-.5``
_NEGATIVE_VALUE = re.compile(r"-\.?\d")


class _Parser(argparse.ArgumentParser):
    """argparse, except that a value starting with a negative number is taken as the value of the option before
    it: ``--start -0.6,0,0`` parses as ``--start=-0.6,0,0``.

    argparse treats any word starting with ``-`` as an option unless the whole word is one number, so
    ``-0.6,0,0`` ends ``--start`` with "expected one argument". The ``--option=value`` form is argparse's own
    way to pass such a value; :meth:`parse_known_args` writes the words in that form before parsing.
    """

    def parse_known_args(self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None):
        words = list(sys.argv[1:] if args is None else args)
        takes_value = {option for action in self._actions if action.nargs is None and action.option_strings
                       for option in action.option_strings}
        joined: list[str] = []
        for word in words:
            if joined and joined[-1] in takes_value and _NEGATIVE_VALUE.match(word):
                joined[-1] = f"{joined[-1]}={word}"
            else:
                joined.append(word)
        return super().parse_known_args(joined, namespace)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mamihoi generate", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, allow_abbrev=False)
    add = parser.add_argument
    add("--ckpt_path", help="checkpoint of a `mamihoi fit` (HOIDiffusionModule)")
    add("--text", action="append", help="the interaction; repeat for several prompts in one batch")
    add("--object", help="mesh file (.obj, .ply, .glb...) or a library object name (e.g. largebox)")
    add("--object_scale", type=float, default=None, help="factor of the mesh's unit to metres (0.001 for mm); "
        "default: the unit (m, cm, mm, inch) that brings its largest extent nearest the training objects' "
        "0.32-1.83 m, with a warning whenever it is a guess")
    add("--object_pose", default=None, metavar="X,Y[,YAW]", help="object's frame-0 footprint centre (m) and yaw "
        "(degrees); default 0,0,0")
    add("--start", default=None, metavar="X,Y[,HEADING]", help="body's frame-0 position (m) and heading "
        "(degrees from +x; without it: facing the object); default: behind the object on the line from it to the "
        "first waypoint, 35 cm from its footprint, facing along that line (inputs.json records the start used)")
    add("--waypoints", default=None, help="JSON or CSV file of frame,x,y rows (see --print_example)")
    add("--frames", type=int, default=None, help="frames to generate at 30 fps (default: the model's window; "
        "longer: overlapping windows)")
    add("--overlap", type=int, default=10, help="frames shared by consecutive windows when --frames is longer "
        "than the model's window (default 10)")
    add("--out", help="output folder (refused if it exists, unless --overwrite)")
    add("--overwrite", action="store_true", help="replace an existing output folder")
    add("--seed", type=int, default=0, help="seed of the first sample (default 0)")
    add("--num_samples", type=int, default=1, help="samples per prompt, seeds seed, seed+1, ... (default 1)")
    add("--sampler", default="dpmpp", choices=("dpmpp", "ddim", "ddpm"), help="sampler (default dpmpp)")
    add("--steps", type=int, default=None, help="denoising steps (default: the sampler's, dpmpp 20)")
    add("--guidance", type=float, default=1.0, help="classifier-free guidance scale (default 1: off)")
    add("--device", default="cpu", help="torch device (cpu, cuda, cuda:1...)")
    add("--cache_dir", default=None, help="cache of object BPS/SDF (default ~/.cache/mamihoi/objects)")
    add("--no_gif", action="store_true", help="skip the GIF previews")
    add("--no_ply", action="store_true", help="skip the per-frame PLY meshes")
    add("--viewer", action="store_true", help="also write each sample's viewer page NAME.html (needs the viewer "
        "extra: pip install 'mamihoi[viewer]')")
    add("--print_example", choices=("json", "csv"), help="print the example waypoints file and exit")
    return parser


def _fail(message: str) -> int:
    sys.stderr.write(f"mamihoi generate: error: {message}\n")
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``mamihoi generate``; returns the exit code."""
    args = build_parser().parse_args(argv)
    if args.print_example:
        sys.stdout.write(example_path(args.print_example).read_text())
        return 0
    missing = [f"--{name}" for name in ("ckpt_path", "text", "object", "out") if not getattr(args, name)]
    if missing:
        return _fail(f"missing {', '.join(missing)} (see `mamihoi generate --help`)")
    out = Path(args.out).expanduser()
    if out.exists() and not args.overwrite:  # before loading anything
        return _fail(f"output folder {out} exists; choose another --out or pass --overwrite")
    from mamihoi.lightning._cli_support import CheckpointError
    from mamihoi.data.text_encoder import TextEncoderWeightsError
    from mamihoi.pipeline import HOIPipeline

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        try:
            pipe = HOIPipeline.from_checkpoint(args.ckpt_path, device=args.device, cache_dir=args.cache_dir)
            result = pipe(args.text, args.object, object_pose=args.object_pose, waypoints=args.waypoints,
                          num_frames=args.frames, overlap=args.overlap, start=args.start, sampler=args.sampler,
                          steps=args.steps, guidance=args.guidance, seed=args.seed, num_samples=args.num_samples,
                          object_scale=args.object_scale)
            paths = result.save(out, overwrite=args.overwrite, gif=not args.no_gif, ply=not args.no_ply,
                                viewer=args.viewer)
        except (CheckpointError, TextEncoderWeightsError, ValueError, TypeError, FileNotFoundError,
                FileExistsError, ImportError) as error:
            _report(caught)
            return _fail(str(error).splitlines()[0] if str(error) else type(error).__name__)
    _report(caught)
    sys.stdout.write(f"wrote {len(result)} sample(s) to {out}: {', '.join(p.name for p in paths)}\n")
    return 0


def _report(caught: list) -> None:
    seen = set()
    for item in caught:
        text = str(item.message).splitlines()[0]
        if issubclass(item.category, UserWarning) and text not in seen:
            seen.add(text)
            sys.stderr.write(f"mamihoi generate: warning: {text}\n")


if __name__ == "__main__":
    sys.exit(main())
