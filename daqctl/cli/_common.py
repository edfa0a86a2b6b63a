"""What several command families share: exit codes, the examples every ``--help`` ends with,
the flags that name a rig and a backend, and reading a document or a card link from them.

Private to :mod:`daqctl.cli`; each family module (``sequences``, ``service``, ``card``,
``trajectories``) registers its commands with these helpers (see ``docs/internals/cli.md``).
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import shtab

from daqctl.errors import ConfigError, SequenceError

EXIT_INPUT = 2
EXIT_INTERLOCK = 3
EXIT_DAQ = 4
EXIT_ESTOP = 5
EXIT_INTERRUPTED = 130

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


def epilog(command: str) -> str:
    """The ``example:`` block that ends ``command``'s ``--help`` (:data:`EXAMPLES`)."""
    lines = EXAMPLES[command]
    return ("example:\n" if len(lines) == 1 else "examples:\n") + "\n".join(f"  {line}" for line in lines)


def add_command(sub: Any, name: str, help: str) -> argparse.ArgumentParser:
    """A subcommand whose ``--help`` ends with its example lines (:data:`EXAMPLES`)."""
    parser: argparse.ArgumentParser = sub.add_parser(
        name, help=help, description=help, epilog=epilog(name), formatter_class=argparse.RawDescriptionHelpFormatter
    )
    return parser


def complete(action: argparse.Action, what: Mapping[str, object] = shtab.FILE) -> argparse.Action:
    """Tell the completion scripts that ``action`` takes a file (``shtab.FILE``) or a directory."""
    action.complete = what  # type: ignore[attr-defined]  # shtab reads this attribute off the action
    return action


def rig_arg(sp: argparse.ArgumentParser) -> None:
    """``--rig``: required unless ``DAQCTL_RIG`` names one."""
    default_rig = os.environ.get("DAQCTL_RIG")
    complete(sp.add_argument("--rig", required=default_rig is None, default=default_rig, help="rig TOML file"))


def tls_args(sp: argparse.ArgumentParser) -> None:
    """``--grpc-ca``, ``--grpc-cert``, ``--grpc-key``: the TLS files of a ``--grpc`` link."""
    for flag, what in (
        ("--grpc-ca", "TLS: CA certificate (PEM) of the server"),
        ("--grpc-cert", "mutual TLS: client certificate (PEM)"),
        ("--grpc-key", "mutual TLS: client private key (PEM)"),
    ):
        complete(sp.add_argument(flag, dest=flag[2:].replace("-", "_"), metavar="FILE", help=what))


def take_over_arg(sp: argparse.ArgumentParser) -> None:
    """``--take-over``: open a card whose owner cannot be proven gone."""
    sp.add_argument(
        "--take-over",
        dest="take_over",
        action="store_true",
        help="take the card from an owner that cannot be proven gone (aborts its generation; logged)",
    )


def backend_args(sp: argparse.ArgumentParser) -> None:
    """``--backend``, ``--grpc`` with its TLS files, ``--take-over`` and ``--sim-speed``."""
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


def read_document(path: Path, what: str) -> bytes:
    """The bytes of a sequence or trajectory file, or a :class:`SequenceError` saying which file and why."""
    try:
        return path.read_bytes()
    except OSError as e:
        raise SequenceError(f"{path}: cannot read {what}: {e.strerror}", code=f"{what}.io") from None


def grpc_link(args: argparse.Namespace) -> Any:
    """The ``--grpc`` link with its TLS files (``None`` for the local library)."""
    from daqctl.drivers.nidaqmx import GrpcLink, GrpcTls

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
    return {"link": grpc_link(args), "take_over": args.take_over, "program": program, "speed": speed}


class ColdClock:
    """Stands in for a driver when only the interlocks' clock is read (validate, plot)."""

    def clock_s(self) -> float:
        return 0.0
