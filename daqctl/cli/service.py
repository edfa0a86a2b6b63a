"""``daqctl serve``: the REST service under uvicorn, its settings from the flags over ``DAQCTL_*`` and the config.

The service itself is in :mod:`api`; this only turns the flags into its settings.
"""

from __future__ import annotations

import argparse
from typing import Any

import shtab

from daqctl.cli._common import add_command, complete, take_over_arg, tls_args
from daqctl.errors import ConfigError


def cmd_serve(args: argparse.Namespace) -> int:
    """Run the REST service under uvicorn."""
    from pydantic import ValidationError

    from api.server import run
    from api.settings import ServiceSettings
    from daqctl.rig import validation_problems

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


def add_parsers(sub: Any) -> None:
    """Register ``serve``: every flag defaults to nothing, so the service's settings decide."""
    s = add_command(sub, "serve", "run the REST service")
    complete(s.add_argument("--rig", help="rig TOML file"))
    s.add_argument("--backend", choices=["sim", "nidaqmx"])
    s.add_argument("--grpc", metavar="HOST:PORT")
    tls_args(s)
    take_over_arg(s)
    s.add_argument("--host")
    s.add_argument("--port", type=int)
    s.add_argument("--estop-port", type=int, dest="estop_port", help="the e-stop listener (default: port + 1)")
    complete(s.add_argument("--state-dir", dest="state_dir", metavar="DIR"), shtab.DIRECTORY)
    s.add_argument("--sim-speed", type=float, dest="sim_speed")
    complete(s.add_argument("--config", help="service config TOML (tokens, limits)"))
    s.add_argument(
        "--log-format",
        dest="log_format",
        choices=["auto", "text", "json"],
        help="logs: text lines on a terminal, JSON lines otherwise and under systemd (auto)",
    )
    s.set_defaults(func=cmd_serve)
