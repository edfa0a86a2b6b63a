"""The card's commands: ``reset-estop``, ``doctor``, ``sim-grpc-server``, ``watchdog`` and ``sim-probe``.

What a person at the card runs to check it, clear the latch a dead owner left on it, guard it
while it plays, or stand a simulated one up behind a gRPC server and read what it outputs.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from daqctl.cli._common import add_command, backend_args, backend_kwargs, complete, grpc_link, rig_arg, tls_args
from daqctl.errors import ConfigError
from daqctl.rig import load_rig


def cmd_reset_estop(args: argparse.Namespace) -> int:
    """Clear the card's latched e-stop when no live owner holds it, once 0 V is written and confirmed.

    The service resets its own latch (``POST /estop/reset``); this is for the latch a dead
    owner left on the card: opening the card takes its lock (refused while any owner lives)
    and writes 0 V first, so the reset is made only with the outputs known at 0 V.
    """
    from daqctl.backends import build_controller

    if args.backend != "nidaqmx":
        raise ConfigError(
            "reset-estop clears a real card's latch (--backend nidaqmx); the simulator keeps none outside a process",
            code="config.backend",
        )
    rig = load_rig(args.rig)
    # the card opened as a run opens it (the owner named on its lock is "daqctl run")
    controller = build_controller(rig, args.backend, **backend_kwargs(args, program="daqctl run"))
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


def cmd_doctor(args: argparse.Namespace) -> int:
    """Tell, in plain words, what of the NI stack and the card was found."""
    from daqctl.cli.doctor import run_doctor

    return run_doctor(load_rig(args.rig), args.grpc, link=grpc_link(args))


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

    link = grpc_link(args)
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


def _add_sim_grpc_server(sub: Any) -> None:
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
        complete(g.add_argument(flag, dest=flag[2:].replace("-", "_"), metavar="FILE", help=what))
    g.set_defaults(func=cmd_sim_grpc_server)


def add_parsers(sub: Any) -> None:
    """Register the card's commands on the CLI's subparsers."""
    from daqctl.watchdog.process import add_arguments as watchdog_arguments
    from daqctl.watchdog.process import run as run_watchdog

    re_ = add_command(sub, "reset-estop", "clear a real card's latched e-stop that no live service holds")
    rig_arg(re_)
    backend_args(re_)
    re_.set_defaults(func=cmd_reset_estop)

    d = add_command(sub, "doctor", "check nidaqmx, the driver or gRPC server, and the card")
    rig_arg(d)
    d.add_argument("--grpc", metavar="HOST:PORT")
    tls_args(d)
    d.set_defaults(func=cmd_doctor)

    _add_sim_grpc_server(sub)

    w = add_command(sub, "watchdog", "the dead-man watchdog: zeros the card when its driving process dies")
    watchdog_arguments(w)
    w.set_defaults(func=run_watchdog)

    sp = add_command(sub, "sim-probe", "what the simulated card outputs now, and the server's sessions")
    sp.add_argument("--grpc", metavar="HOST:PORT", required=True, help="the simulated device server")
    tls_args(sp)
    sp.add_argument("--json", action="store_true", help='print {"outputs_v": {...}, "sessions": [...]}')
    sp.set_defaults(func=cmd_sim_probe)
