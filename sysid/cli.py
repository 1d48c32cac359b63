"""``worm-sysid``: identification commands.

Each subcommand lives in its own module and registers itself with one
``add_<name>_parser(subparsers)`` function that sets ``func`` (``args -> exit code``).
Bad input is reported by raising :class:`InputError` (one line, exit code 2); anything else is a
bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from worm_env.errors import InputError  # noqa: E402  (re-exported: the project's one error family)

__all__ = ["InputError", "build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    from sysid.emps import add_emps_parser

    parser = argparse.ArgumentParser(
        prog="worm-sysid",
        description="System identification: worm-robot runs and the EMPS benchmark rig.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    # ---- subcommands: one add_<name>_parser per module -------------------------------------
    # `identify` and `synth` (worm-robot identification) register here, e.g.
    #     from sysid.identify import add_identify_parser; add_identify_parser(sub)
    #     from sysid.synth import add_synth_parser; add_synth_parser(sub)
    from sysid.identify import add_identify_parser
    from sysid.synth import add_synth_parser

    add_identify_parser(sub)
    add_synth_parser(sub)
    add_emps_parser(sub)
    # -----------------------------------------------------------------------------------------
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except InputError as exc:
        msg = " ".join(str(exc).split())  # guaranteed single line
        print(f"worm-sysid {args.command}: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    # `python -m sysid.cli`: run the importable module's main, so that InputError raised by the
    # subcommand modules (imported from `sysid.cli`) is the class caught here
    from sysid.cli import main as _main

    sys.exit(_main())
