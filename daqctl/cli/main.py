"""``daqctl``: play, validate and plot sequences; serve the API; check and simulate the card.

Bad input (malformed JSON, unknown coil, over-limit current, NaN, a bad rig) exits
non-zero with one clear line per problem, before any driver is opened: nothing
is written to any channel.

Exit codes: 0 ok; 2 bad input (rig, sequence, trajectory, step table; an unreachable target);
3 an interlock refused it;
4 the DAQ failed (outputs left at 0 V); 5 the card's e-stop is latched (``daqctl reset-estop``);
1 anything else.

On a real card every run starts from the card's own state, kept beside its lock whatever the
link: the coils' heat, the e-stop latch (the service's too) and the MPMs' corners.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import os
import sys
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from daqctl.errors import (
    ConfigError,
    DaqctlError,
    DaqError,
    EStopLatched,
    InterlockTripped,
    PlanningError,
    SequenceError,
)
from daqctl.jsonio import loads_strict
from daqctl.models import SequenceSummary
from daqctl.rig.config import Rig, load_rig
from daqctl.sequences.document import Sequence, parse_sequence, parse_sequence_json, readable_items
from daqctl.terminal.logqueue import QueuedHandler

EXIT_INPUT = 2
EXIT_INTERLOCK = 3
EXIT_DAQ = 4
EXIT_ESTOP = 5
EXIT_INTERRUPTED = 130


def read_document(path: Path, what: str) -> bytes:
    """The bytes of a sequence or trajectory file, or a :class:`SequenceError` saying which file and why."""
    try:
        return path.read_bytes()
    except OSError as e:
        raise SequenceError(f"{path}: cannot read {what}: {e.strerror}", code=f"{what}.io") from None


def _load_inputs(args: argparse.Namespace) -> tuple[Rig, Sequence]:
    rig = load_rig(args.rig)
    path = Path(args.sequence)
    return rig, parse_sequence_json(read_document(path, "sequence"), str(path))


def _read_sequence(args: argparse.Namespace, controller: Any) -> Sequence:
    """The sequence file, read for ``controller``'s rig; refused with every problem at once.

    A document the schema refuses is still judged item by item against the rig (its
    interlocks from ``controller``'s state), so one refusal lists every problem
    (:meth:`~daqctl.control.controller.RigController.every_problem`); nothing is played.
    """
    path = Path(args.sequence)
    data = loads_strict(read_document(path, "sequence"), str(path))
    try:
        return parse_sequence(data, str(path))
    except SequenceError as e:
        part = readable_items(data)
        if part is None:
            raise
        raise controller.every_problem(e, *part) from None


def _print_summary(s: SequenceSummary, out: Any) -> None:
    print(
        f"duration        {s.duration_s:.6f} s ({s.samples_per_channel} samples/channel at {s.sample_rate_hz:g} Hz)",
        file=out,
    )
    print(f"pulses          {s.pulse_count} ({s.step_count} displacement steps, {s.ramp_count} ramps)", file=out)
    if s.outcome:
        print(f"outcome         {s.outcome}", file=out)
    print("coil            peak A   I²t headroom   duty", file=out)
    for coil, peak in s.peak_current_a.items():
        print(
            f"  {coil:<12} {peak:7.3f}   {s.i2t_headroom.get(coil, 1.0):12.1%}   {s.duty_peak.get(coil, 0.0):5.1%}",
            file=out,
        )
    print("final corners   " + ", ".join(f"{a} {c or 'unknown'}" for a, c in s.final_corners.items()), file=out)
    if s.plate is not None:
        dx, dy = s.plate.displacement_um
        turned = "" if s.plate.final_rotation_mrad is None else f", turned {s.plate.final_rotation_mrad:.3f} mrad"
        print(f"plate           moved ({dx:.2f}, {dy:.2f}) µm in {len(s.plate.steps_um)} steps{turned}", file=out)


def _grpc_link(args: argparse.Namespace) -> Any:
    """The ``--grpc`` link with its TLS files (``None`` for the local library)."""
    from daqctl.drivers.nidaqmx.grpc_link import GrpcLink, GrpcTls

    ca, cert, key = (getattr(args, k, None) for k in ("grpc_ca", "grpc_cert", "grpc_key"))
    if args.grpc is None:
        if ca or cert or key:
            raise ConfigError("--grpc-ca/--grpc-cert/--grpc-key need --grpc HOST:PORT", code="config.tls")
        return None
    if (cert or key) and not ca:
        raise ConfigError("--grpc-cert/--grpc-key need --grpc-ca (the CA of the server)", code="config.tls")
    tls = GrpcTls(Path(ca), Path(cert) if cert else None, Path(key) if key else None) if ca else None
    return GrpcLink(args.grpc, tls=tls)


def backend_kwargs(args: argparse.Namespace, program: str = "daqctl") -> dict[str, Any]:
    """What the backend flags (``--grpc``, its TLS files, ``--take-over``, ``--sim-speed``) ask of
    ``build_controller``."""
    speed = args.sim_speed if args.backend == "sim" and args.sim_speed is not None else math.inf
    return {"link": _grpc_link(args), "take_over": args.take_over, "program": program, "speed": speed}


def _build(args: argparse.Namespace, rig: Rig, *, realtime: bool) -> Any:
    from daqctl.backends import build_controller

    speed = math.inf
    if args.backend == "sim" and (realtime or args.sim_speed is not None):
        speed = args.sim_speed or 1.0
    link = _grpc_link(args)
    if link is not None and args.backend != "nidaqmx":
        raise ConfigError("--grpc needs --backend nidaqmx", code="config.backend")
    _state_dir_is_for_the_simulator(args)
    return build_controller(rig, args.backend, link=link, speed=speed, program="daqctl run", take_over=args.take_over)


def cmd_run(args: argparse.Namespace) -> int:
    """Play a sequence and print its summary."""
    from daqctl.control.controller import RigController
    from daqctl.terminal import SequenceWatch, cli_display

    rig = load_rig(args.rig)
    # Read before the card is opened; a refused document is judged further from cold (what its
    # items ask for alone does not depend on the heat), and nothing opens or plays.
    seq = _read_sequence(args, RigController(rig, _ColdClock()))  # type: ignore[arg-type]  # only clock_s()
    controller = _build(args, rig, realtime=args.realtime)
    opened = False
    try:
        with controller, _shared_heat(args, controller):
            opened = True  # a refused or failed open wrote nothing: the card is not ours to report on
            real_time = args.backend == "nidaqmx" or args.realtime or args.sim_speed is not None
            display = cli_display(json=args.json, forced=args.progress, waits=real_time)
            with display, SequenceWatch(display, controller):
                # run() compiles and checks every interlock before the first sample is written.
                summary = controller.run(seq)
    except DaqError:
        if opened and controller.outputs != "zero":
            print("error: the outputs could NOT be confirmed at 0 V; switch the converters off", file=sys.stderr)
        raise
    except KeyboardInterrupt:
        # The player aborted and wrote 0 V, and close() wrote it again; say so only if one succeeded.
        if controller.outputs == "zero":
            print("interrupted: outputs zeroed", file=sys.stderr)
        else:
            print(
                "interrupted: the outputs could NOT be confirmed at 0 V; switch the converters off and check the rig",
                file=sys.stderr,
            )
        return EXIT_INTERRUPTED
    if args.json:
        print(summary.model_dump_json(indent=2, exclude_none=True))
    else:
        _print_summary(summary, sys.stdout)
    return 0 if summary.outcome == "completed" else 1


def cmd_validate(args: argparse.Namespace) -> int:
    """Compile and check a sequence without playing it."""
    from daqctl.control.controller import RigController

    rig = load_rig(args.rig)
    # Validation needs no card: only the rig's limits and a clock starting cold.
    controller = RigController(rig, _ColdClock())  # type: ignore[arg-type]  # only clock_s() is used
    with _shared_heat(args, controller):
        seq = _read_sequence(args, controller)
        summary = controller.validate(seq)
    if args.json:
        print(summary.model_dump_json(indent=2, exclude_none=True))
    else:
        print("valid")
        _print_summary(summary, sys.stdout)
    return 0


def _state_dir_is_for_the_simulator(args: argparse.Namespace) -> None:
    """A real card's heat is in its own state file, which every run reads: ``--state-dir`` would be a second one."""
    if getattr(args, "state_dir", None) is not None and getattr(args, "backend", "sim") == "nidaqmx":
        raise ConfigError(
            "--state-dir is for the simulator: on a real card every run starts from the card's own state "
            "(heat, e-stop latch, corners) beside its lock, with no flag",
            code="config.state_dir",
        )


@contextmanager
def _shared_heat(args: argparse.Namespace, controller: Any) -> Iterator[None]:
    """``--state-dir``: the coils' heat in the service's journal there, read before the check, saved after.

    For the simulator (and ``validate``); a real card's controller read the card's own state when it opened.
    """
    if args.state_dir is None:
        yield
        return
    from api.container import JOURNAL_FILE
    from daqctl.service.journal import Journal, JournalHeatStore

    journal = Journal(Path(args.state_dir) / JOURNAL_FILE)
    try:
        controller.attach_heat_store(JournalHeatStore(journal))
        yield
    finally:
        journal.close()


class _ColdClock:
    """Stands in for a driver when only the interlocks' clock is read (validate, plot)."""

    def clock_s(self) -> float:
        return 0.0


def cmd_reset_estop(args: argparse.Namespace) -> int:
    """Clear the card's latched e-stop when no live owner holds it, once 0 V is written and confirmed.

    The service resets its own latch (``POST /estop/reset``); this is for the latch a dead
    owner left on the card: opening the card takes its lock (refused while any owner lives)
    and writes 0 V first, so the reset is made only with the outputs known at 0 V.
    """
    if args.backend != "nidaqmx":
        raise ConfigError(
            "reset-estop clears a real card's latch (--backend nidaqmx); the simulator keeps none outside a process",
            code="config.backend",
        )
    rig = load_rig(args.rig)
    controller = _build(args, rig, realtime=False)
    with controller:
        card = controller.card
        if card is None:
            raise ConfigError("this backend keeps no state of the card", code="config.backend")
        reason = controller.interlocks.estop_reason
        if reason is None:
            print(f"the e-stop of card {card.key} is not latched")
            return 0
        controller.reset_estop()  # the card's latch too; raises OutputsUnknown unless the open's 0 V was confirmed
    print(f"e-stop of card {card.key} reset (it was latched: {reason}); outputs at 0 V")
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    """Draw each coil's current waveform to a PNG."""
    from daqctl.cli.plot import plot_compiled
    from daqctl.sequences.compiler import compile_sequence

    rig, seq = _load_inputs(args)
    compiled = compile_sequence(rig, seq)
    plot_compiled(compiled, args.output)
    print(f"wrote {args.output}")
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    """Run the REST service under uvicorn."""
    from pydantic import ValidationError

    from api.server import run
    from api.settings import ServiceSettings
    from daqctl.rig.config import validation_problems

    overrides: dict[str, Any] = {}
    keys = ("rig", "backend", "host", "port", "estop_port", "state_dir", "sim_speed", "grpc", "config", "log_format")
    for key in (*keys, "grpc_ca", "grpc_cert", "grpc_key"):
        v = getattr(args, key, None)
        if v is not None:
            overrides["rig_path" if key == "rig" else ("config_path" if key == "config" else key)] = v
    if args.take_over:
        overrides["grpc_take_over"] = True
    try:
        settings = ServiceSettings(**overrides)
    except ValidationError as e:  # a bad flag, DAQCTL_* variable or config key (a short token, say)
        raise ConfigError("invalid service settings", validation_problems(e), code="config.service") from None
    return run(settings)


def cmd_doctor(args: argparse.Namespace) -> int:
    """Tell, in plain words, what of the NI stack and the card was found."""
    from daqctl.cli.doctor import run_doctor

    return run_doctor(load_rig(args.rig), args.grpc, link=_grpc_link(args))


def cmd_sim_grpc_server(args: argparse.Namespace) -> int:
    """Run the simulated NI-DAQmx gRPC device server."""
    from daqctl.sim_backend.grpc_server import ServerTls, serve

    if (args.tls_cert is None) != (args.tls_key is None):
        raise ConfigError("--tls-cert and --tls-key go together", code="config.tls")
    if args.tls_client_ca and not args.tls_cert:
        raise ConfigError("--tls-client-ca needs --tls-cert/--tls-key", code="config.tls")
    tls = None
    if args.tls_cert is not None:
        client_ca = Path(args.tls_client_ca) if args.tls_client_ca else None
        tls = ServerTls(Path(args.tls_cert), Path(args.tls_key), client_ca)
    speed = math.inf if args.sim_speed is None else args.sim_speed
    serve(load_rig(args.rig), args.host, args.port, speed=speed, tls=tls)
    return 0


def cmd_sim_probe(args: argparse.Namespace) -> int:
    """Print what the simulated card outputs now and which sessions its server holds."""
    import json

    from daqctl.sim_backend.grpc_server.probe import read_probe

    link = _grpc_link(args)
    channel, _ = link.connect()
    try:
        answer = read_probe(channel, where=f"the gRPC server at {link.address}")
    finally:
        channel.close()
    if args.json:
        print(json.dumps(answer, indent=2, sort_keys=True))
        return 0
    print("outputs   " + "  ".join(f"{ch} {v:+.4f} V" for ch, v in answer["outputs_v"].items()))
    for session in answer["sessions"]:
        print(f"session   {session['name']!r}: {session['state']}, {session['samples_generated']} samples generated")
    for rid, client in answer.get("reservations", {}).items():
        print(f"reserved  {rid!r} by {client!r}")
    return 0


#: What ``--help`` ends with, per command: a line to copy, on the rig and files the repository ships.
EXAMPLES = {
    "daqctl": [
        "daqctl run examples/sequences/steps-2x2.json --rig deploy/rigs/daa-2x2.toml",
        "daqctl --print-completion bash > ~/.local/share/bash-completion/completions/daqctl",
    ],
    "run": [
        "daqctl run examples/sequences/steps-2x2.json --rig deploy/rigs/daa-2x2.toml --realtime",
        "daqctl run steps.json --rig lab.toml --backend nidaqmx --grpc 192.168.1.20:31763 --json",
    ],
    "validate": ["daqctl validate examples/sequences/steps-2x2.json --rig deploy/rigs/daa-2x2.toml --json"],
    "plot": ["daqctl plot examples/sequences/sawtooth.json --rig deploy/rigs/daa-2x2.toml -o sawtooth.png"],
    "serve": [
        "daqctl serve --rig deploy/rigs/daa-2x2.toml --backend sim --state-dir state",
        "daqctl serve --config /etc/daqctl/service.toml --log-format json",
    ],
    "doctor": ["daqctl doctor --rig deploy/rigs/daa-2x2.toml --grpc 127.0.0.1:31763"],
    "reset-estop": ["daqctl reset-estop --rig deploy/rigs/daa-2x2.toml --backend nidaqmx --grpc 127.0.0.1:31763"],
    "sim-grpc-server": ["daqctl sim-grpc-server --rig deploy/rigs/daa-2x2.toml --port 31763 --sim-speed 1"],
    "sim-probe": ["daqctl sim-probe --grpc 127.0.0.1:31763 --json"],
    "watchdog": ["daqctl watchdog --listen 127.0.0.1:8765"],
    "step-table": ["daqctl step-table --rig deploy/rigs/daa-2x2.toml --backend sim -o steps.csv"],
    "plan": [
        "daqctl plan examples/trajectories/rectangle-2x2.json --rig deploy/rigs/daa-2x2.toml --run --backend sim",
    ],
    "journal": [
        "daqctl journal prune --state-dir state --keep-days 30 --keep-jobs 10000",
        "daqctl journal prune --state-dir state --vacuum",
    ],
}


def _epilog(command: str) -> str:
    lines = EXAMPLES[command]
    return ("example:\n" if len(lines) == 1 else "examples:\n") + "\n".join(f"  {line}" for line in lines)


def add_command(sub: Any, name: str, help: str) -> argparse.ArgumentParser:
    """A subcommand whose ``--help`` ends with its example lines (:data:`EXAMPLES`)."""
    parser: argparse.ArgumentParser = sub.add_parser(
        name, help=help, description=help, epilog=_epilog(name), formatter_class=argparse.RawDescriptionHelpFormatter
    )
    return parser


def _complete(action: argparse.Action, what: Mapping[str, object]) -> argparse.Action:
    """Tell the completion scripts that ``action`` takes a file (``shtab.FILE``) or a directory."""
    action.complete = what  # type: ignore[attr-defined]  # shtab reads this attribute off the action
    return action


def version() -> str:
    """The installed package's version (``unknown`` in a checkout that was never installed)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as package_version

    try:
        return package_version("daqctl")
    except PackageNotFoundError:
        return "unknown (not installed: pip install -e .)"


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    import shtab

    p = argparse.ArgumentParser(
        prog="daqctl",
        description="Play, validate and plot sequences; serve the API; check and simulate the card.",
        epilog=_epilog("daqctl"),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {version()}")
    shtab.add_argument_to(p, "--print-completion", help="print a completion script for this shell and exit")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    default_rig = os.environ.get("DAQCTL_RIG")
    file, directory = shtab.FILE, shtab.DIRECTORY

    def rig_arg(sp: argparse.ArgumentParser) -> None:
        _complete(
            sp.add_argument("--rig", required=default_rig is None, default=default_rig, help="rig TOML file"), file
        )

    def state_dir_arg(sp: argparse.ArgumentParser) -> None:
        state_dir = sp.add_argument(
            "--state-dir",
            dest="state_dir",
            metavar="DIR",
            help="the service's state directory: start from the coils' heat stored there (and store it back)",
        )
        _complete(state_dir, directory)

    def sequence_arg(sp: argparse.ArgumentParser) -> None:
        _complete(sp.add_argument("sequence", help="sequence JSON file"), file)

    def tls_args(sp: argparse.ArgumentParser) -> None:
        for flag, what in (
            ("--grpc-ca", "TLS: CA certificate (PEM) of the server"),
            ("--grpc-cert", "mutual TLS: client certificate (PEM)"),
            ("--grpc-key", "mutual TLS: client private key (PEM)"),
        ):
            _complete(sp.add_argument(flag, dest=flag[2:].replace("-", "_"), metavar="FILE", help=what), file)

    def take_over_arg(sp: argparse.ArgumentParser) -> None:
        sp.add_argument(
            "--take-over",
            dest="take_over",
            action="store_true",
            help="take the card from an owner that cannot be proven gone (aborts its generation; logged)",
        )

    def backend_args(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--backend", choices=["sim", "nidaqmx"], default="sim")
        sp.add_argument("--grpc", metavar="HOST:PORT", help="reach the card through NI's gRPC device server")
        tls_args(sp)
        take_over_arg(sp)
        sp.add_argument(
            "--sim-speed",
            type=float,
            dest="sim_speed",
            help="simulator: device seconds per wall second (default: virtual time)",
        )

    r = add_command(sub, "run", "play a sequence and print its summary")
    sequence_arg(r)
    rig_arg(r)
    backend_args(r)
    r.add_argument("--json", action="store_true", help="print the summary as JSON (no progress)")
    r.add_argument("--realtime", action="store_true", help="simulator: play at the card's pace (shows progress)")
    r.add_argument(
        "--progress",
        action="store_true",
        help="show progress even when stderr is not a terminal (it shows on a terminal, on the card or in real time)",
    )
    state_dir_arg(r)
    r.set_defaults(func=cmd_run)

    v = add_command(sub, "validate", "compile and check a sequence; play nothing")
    sequence_arg(v)
    rig_arg(v)
    v.add_argument("--json", action="store_true", help="print the summary as JSON")
    state_dir_arg(v)
    v.set_defaults(func=cmd_validate)

    pl = add_command(sub, "plot", "draw the per-coil current waveform")
    sequence_arg(pl)
    rig_arg(pl)
    _complete(pl.add_argument("-o", "--output", required=True, help="PNG file to write"), file)
    pl.set_defaults(func=cmd_plot)

    s = add_command(sub, "serve", "run the REST service")
    _complete(s.add_argument("--rig", help="rig TOML file"), file)
    s.add_argument("--backend", choices=["sim", "nidaqmx"])
    s.add_argument("--grpc", metavar="HOST:PORT")
    tls_args(s)
    take_over_arg(s)
    s.add_argument("--host")
    s.add_argument("--port", type=int)
    s.add_argument("--estop-port", type=int, dest="estop_port", help="the e-stop listener (default: port + 1)")
    _complete(s.add_argument("--state-dir", dest="state_dir", metavar="DIR"), directory)
    s.add_argument("--sim-speed", type=float, dest="sim_speed")
    _complete(s.add_argument("--config", help="service config TOML (tokens, limits)"), file)
    s.add_argument(
        "--log-format",
        dest="log_format",
        choices=["auto", "text", "json"],
        help="logs: text lines on a terminal, JSON lines otherwise and under systemd (auto)",
    )
    s.set_defaults(func=cmd_serve)

    re_ = add_command(sub, "reset-estop", "clear a real card's latched e-stop that no live service holds")
    rig_arg(re_)
    backend_args(re_)
    re_.set_defaults(func=cmd_reset_estop)

    d = add_command(sub, "doctor", "check nidaqmx, the driver or gRPC server, and the card")
    rig_arg(d)
    d.add_argument("--grpc", metavar="HOST:PORT")
    tls_args(d)
    d.set_defaults(func=cmd_doctor)

    g = add_command(sub, "sim-grpc-server", "run the simulated NI-DAQmx gRPC device server")
    rig_arg(g)
    g.add_argument("--host", default="127.0.0.1")
    g.add_argument("--port", type=int, default=31763)
    g.add_argument(
        "--sim-speed", type=float, dest="sim_speed", help="device seconds per wall second (default: virtual time)"
    )
    for flag, what in (
        ("--tls-cert", "serve TLS with this certificate (PEM)"),
        ("--tls-key", "... and its private key (PEM)"),
        ("--tls-client-ca", "mutual TLS: CA of the clients"),
    ):
        _complete(g.add_argument(flag, dest=flag[2:].replace("-", "_"), metavar="FILE", help=what), file)
    g.set_defaults(func=cmd_sim_grpc_server)

    from daqctl.watchdog.process import add_arguments as watchdog_arguments
    from daqctl.watchdog.process import run as run_watchdog

    w = add_command(sub, "watchdog", "the dead-man watchdog: zeros the card when its driving process dies")
    watchdog_arguments(w)
    w.set_defaults(func=run_watchdog)

    sp = add_command(sub, "sim-probe", "what the simulated card outputs now, and the server's sessions")
    sp.add_argument("--grpc", metavar="HOST:PORT", required=True, help="the simulated device server")
    tls_args(sp)
    sp.add_argument("--json", action="store_true", help='print {"outputs_v": {...}, "sessions": [...]}')
    sp.set_defaults(func=cmd_sim_probe)

    from daqctl.cli.trajectories import add_parsers  # step-table, plan

    add_parsers(sub, add_command, rig_arg, backend_args, lambda a: _complete(a, file))
    from daqctl.service.retention import add_parser as add_journal_parser  # journal prune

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
