"""``daqctl``: play, validate and plot sequences; serve the API; check and simulate the card.

Bad input (malformed JSON, unknown coil, over-limit current, NaN, a bad rig) exits non-zero with
one clear line per problem, before any driver is opened: nothing is written to any channel.
Exit codes: 0 ok; 2 bad input (rig, sequence, trajectory, step table; an unreachable target);
3 an interlock refused it; 4 the DAQ failed (outputs left at 0 V); 5 the card's e-stop is latched
(``daqctl reset-estop``); 1 anything else. The commands live one family a module
(``docs/internals/cli.md``); this module assembles the parser and turns errors into exit codes.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import sys
from collections.abc import Iterator

from daqctl.cli import card, sequences, service, trajectories
from daqctl.cli._common import (
    EXAMPLES,
    EXIT_DAQ,
    EXIT_ESTOP,
    EXIT_INPUT,
    EXIT_INTERLOCK,
    EXIT_INTERRUPTED,
    add_command,
    epilog,
)
from daqctl.errors import (
    ConfigError,
    DaqctlError,
    DaqError,
    EStopLatched,
    InterlockTripped,
    PlanningError,
    SequenceError,
)
from daqctl.terminal.logqueue import QueuedHandler

__all__ = [
    "EXAMPLES",
    "EXIT_DAQ",
    "EXIT_ESTOP",
    "EXIT_INPUT",
    "EXIT_INTERLOCK",
    "EXIT_INTERRUPTED",
    "build_parser",
    "main",
    "version",
]


def version() -> str:
    """The installed package's version (``unknown`` in a checkout that was never installed)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as package_version

    try:
        return package_version("daqctl")
    except PackageNotFoundError:
        return "unknown (not installed: pip install -e .)"


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface: each command family adds its own subcommands, in the order ``--help`` lists them."""
    import shtab

    from daqctl.service.retention import add_parser as add_journal_parser  # journal prune

    p = argparse.ArgumentParser(
        prog="daqctl",
        description="Play, validate and plot sequences; serve the API; check and simulate the card.",
        epilog=epilog("daqctl"),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {version()}")
    shtab.add_argument_to(p, "--print-completion", help="print a completion script for this shell and exit")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for family in (sequences, service, card, trajectories):
        family.add_parsers(sub)
    add_journal_parser(sub, add_command)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point: run a subcommand, turning every daqctl error into located lines and an exit code."""
    try:
        with _warnings_queued():
            return _main(argv)
    except BrokenPipeError:
        # `daqctl ... | head`: the reader left (what was played was zeroed before anything was
        # printed). stdout now points nowhere so the interpreter's last flush does not fail again.
        with contextlib.suppress(OSError, ValueError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1


@contextlib.contextmanager
def _warnings_queued() -> Iterator[None]:
    """Warnings and errors to stderr through a queue (:mod:`daqctl.terminal.logqueue`) while a command runs.

    Why: without a handler Python writes them to stderr on the thread that logs, and a stalled
    stderr (Ctrl-S on the terminal, a full pipe) would hold the zero thread that logs "abort failed;
    writing 0 V alone" before its zero. ``daqctl serve`` replaces this with the service's logs.
    """
    root = logging.getLogger()
    if root.handlers:  # configured already (an embedding program, pytest's capture): theirs
        yield
        return
    target = logging.StreamHandler(sys.stderr)
    target.setFormatter(logging.Formatter("%(message)s"))
    handler = QueuedHandler(target)
    handler.setLevel(logging.WARNING)
    root.addHandler(handler)
    try:
        yield
    finally:
        if handler in root.handlers:
            root.removeHandler(handler)
        handler.close()  # what was queued is written before the exit code


def _main(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)
    try:
        code: int = args.func(args)
        return code
    except DaqctlError as e:
        for line in e.lines():
            print(f"error: {line}", file=sys.stderr)
        if isinstance(e, (ConfigError, SequenceError, PlanningError)):
            return EXIT_INPUT
        if isinstance(e, EStopLatched):
            _estop_hint()
            return EXIT_ESTOP
        if isinstance(e, InterlockTripped):
            return EXIT_INTERLOCK
        if isinstance(e, DaqError):
            return EXIT_DAQ
        return 1
    except KeyboardInterrupt:  # outside a run nothing drives the outputs (cmd_run reports its own)
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _estop_hint() -> None:
    print(
        "hint: reset it where it was latched: the service (POST /estop/reset); with no service running, "
        "daqctl reset-estop --rig RIG --backend nidaqmx [--grpc HOST:PORT]",
        file=sys.stderr,
    )


if __name__ == "__main__":
    sys.exit(main())
