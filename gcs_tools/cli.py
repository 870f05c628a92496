"""`quadsto-gcs`: one entry point, one subcommand per ground-station tool.

To add a tool, add a line to COMMANDS: name -> (module, help). The module provides
`add_arguments(parser)` to declare its options and `run(args) -> int` (the exit status), and
optionally CLI_DESCRIPTION (the --help text; default its docstring's first paragraph).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from quadsto_sitl.cli_vocab import NoAbbrevParser

COMMANDS: dict[str, tuple[str, str]] = {
    "disturb": ("gcs_tools.disturb", "push, clear, show and watch disturbances over Zenoh"),
    "monitor": ("gcs_tools.monitor", "live terminal view of a vehicle over MAVLink"),
    "report": ("gcs_tools.report", "tracking metrics and figures from a recorded flight (.tlog)"),
    "qgc-check": ("gcs_tools.qgc_connect", "replay QGroundControl's connect sequence, check "
                  "PX4's answers"),
    "export": ("gcs_tools.export", "convert a .tlog to MCAP (Foxglove, PlotJuggler) or CSV"),
    "vehicles": ("gcs_tools.vehicles", "list the live vehicles (Zenoh liveliness, MAVLink "
                                       "heartbeats)"),
}

# The tools whose modules import numpy (all but `vehicles`).
NUMPY_COMMANDS = ("disturb", "monitor", "report", "qgc-check", "export")


def build_parser(selected: str | None = None) -> argparse.ArgumentParser:
    """The parser; only `selected`'s module is imported (all of them when None)."""
    parser = NoAbbrevParser(prog="quadsto-gcs", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                parser_class=NoAbbrevParser)
    for name, (module, help_text) in COMMANDS.items():
        if selected is not None and name != selected:
            sub.add_parser(name, help=help_text, allow_abbrev=False)
            continue
        mod = importlib.import_module(module)
        p = sub.add_parser(name, help=help_text, allow_abbrev=False,
                           formatter_class=argparse.RawDescriptionHelpFormatter,
                           description=getattr(mod, "CLI_DESCRIPTION", None)
                           or (mod.__doc__ or "").split("\n\n")[0])
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    as_program = argv is None
    argv = sys.argv[1:] if argv is None else list(argv)
    if os.environ.get("RUST_LOG"):  # Zenoh's log to stderr: stdout carries JSON output
        from vehicle.zenoh_channel import route_zenoh_log_to_stderr
        route_zenoh_log_to_stderr()
    first = next((a for a in argv if not a.startswith("-")), None)
    start_up = first in NUMPY_COMMANDS and not {"-h", "--help"} & set(argv)
    if start_up:  # as quadsto-sitl's: numpy without BLAS threads, the collector held
        from quadsto_sitl import jit_target
        if as_program:
            jit_target.hold_gc()
        jit_target.import_numpy()
    # No (or an unknown) command: stubs only, so `quadsto-gcs --help` imports no tool.
    args = build_parser(first if first in COMMANDS else "").parse_args(argv)
    if start_up:
        jit_target.release_gc()  # the tool's modules are imported
    try:
        return int(args._run(args))
    except KeyboardInterrupt:
        return 130
    except RuntimeError as exc:  # ChannelError and friends: a message, not a traceback
        print(f"quadsto-gcs {args.command}: {exc}", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
