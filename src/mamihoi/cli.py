"""The ``mamihoi`` command (also ``python -m mamihoi``).

``mamihoi fit|validate|test|predict ...`` runs the LightningCLI of :mod:`mamihoi.lightning.cli`; ``mamihoi demo``
runs the offline demo (:mod:`mamihoi.lightning.demo`); ``mamihoi generate`` generates a user's interaction from a
checkpoint (:mod:`mamihoi.pipeline.cli`); ``mamihoi view`` shows a result in the browser or exports its page
(:mod:`mamihoi.viz.viewer`); ``mamihoi config list|print|path|copy`` gives the shipped configs
(:mod:`mamihoi.config_files`). ``--version`` and the top-level help answer at once:
Lightning (a few seconds to import) is only imported for the subcommands that need it.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from mamihoi import __version__

SUBCOMMANDS = ("fit", "validate", "test", "predict")
#: every subcommand, in the order of the help text
ALL_SUBCOMMANDS = (*SUBCOMMANDS, "generate", "view", "demo", "config")

HELP = f"""usage: mamihoi [-h] [--version] {{{",".join(ALL_SUBCOMMANDS)}}} ...

MaMi-HOI {__version__}: text-, geometry- and waypoint-conditioned human-object interaction synthesis by diffusion.

subcommands:
  fit        train a model:            mamihoi fit --config configs/base.yaml [--config configs/chois.yaml]
  validate   validation losses/metrics: mamihoi validate --config configs/base.yaml --ckpt_path last.ckpt
  test       the paper's metric table: mamihoi test --config configs/base.yaml --ckpt_path best.ckpt
  predict    write samples (npz/GIF):  mamihoi predict --config configs/base.yaml --ckpt_path best.ckpt
  generate   your own interaction:  mamihoi generate --ckpt_path best.ckpt --text "..." --object chair.obj --out DIR
  view       a result in the browser: mamihoi view DIR [--export page.html]  (pip install 'mamihoi[viewer]')
  demo       offline demo on synthetic data (CPU, 1200 steps): mamihoi demo --output outputs/demo
  config     the shipped configs:      mamihoi config list | print NAME | copy NAME DEST

configs/base.yaml is the paper's full model; every other config is an overlay on it (give both, base first).
`mamihoi <subcommand> --help` lists every option; `--print_config` prints the full resolved config.

options:
  -h, --help  show this help message and exit
  --version   show the version and exit
"""


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command on ``argv`` (default: ``sys.argv[1:]``); returns the process exit code."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        sys.stdout.write(HELP)
        return 0
    if args[0] == "--version":
        sys.stdout.write(f"mamihoi {__version__}\n")
        return 0
    if args[0] == "demo":
        from mamihoi.lightning.demo import main as demo_main

        return demo_main(args[1:])
    if args[0] == "generate":
        from mamihoi.pipeline.cli import main as generate_main

        return generate_main(args[1:])
    if args[0] == "config":
        from mamihoi.config_files import main as config_main

        return config_main(args[1:])
    if args[0] == "view":  # the interactive viewer / HTML export (mamihoi.viz.viewer; needs the viewer extra)
        from mamihoi.viz.viewer import main as view_main

        return view_main(args[1:])
    if args[0] not in SUBCOMMANDS:
        sys.stderr.write(f"mamihoi: unknown subcommand {args[0]!r}; choose from "
                         f"{', '.join(ALL_SUBCOMMANDS)} (see `mamihoi --help`)\n")
        return 2
    from mamihoi.lightning.cli import cli_main

    try:
        cli_main(None if argv is None else args)
    except SystemExit as exit_:  # argument errors exit through jsonargparse
        return exit_.code if isinstance(exit_.code, int) else (0 if exit_.code is None else 1)
    return 0
