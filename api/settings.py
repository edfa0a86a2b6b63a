"""The service's settings: one pydantic ``BaseSettings``.

Precedence, highest first: values passed in (the CLI's flags), ``DAQCTL_*``
environment variables, the service TOML file (``config=`` / ``--config`` /
``DAQCTL_CONFIG``), the defaults. ``None`` passed in means "not given" so a CLI
can forward every flag without masking the file or the environment.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, SecretStr, field_validator
from pydantic_settings import (
    BaseSettings,
    InitSettingsSource,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
    TomlConfigSettingsSource,
)

from daqctl.drivers.nidaqmx import GrpcLink, GrpcTls
from daqctl.errors import ConfigError
from daqctl.service.auth import MIN_TOKEN_LENGTH
from daqctl.service.logs import LogFormat

DEFAULT_RIG = Path(__file__).resolve().parent.parent / "deploy" / "rigs" / "daa-2x2.toml"


class TokenConfig(BaseModel):
    """One bearer token: who holds it and what it may do."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: Annotated[str, Field(min_length=1, max_length=100)]
    role: Literal["viewer", "camera", "operator"]
    token: Annotated[SecretStr, Field(min_length=MIN_TOKEN_LENGTH)]


class ServiceSettings(BaseSettings):
    """Everything ``daqctl serve`` needs."""

    model_config = SettingsConfigDict(env_prefix="DAQCTL_", extra="forbid", validate_default=True)

    config: Path | None = Field(default=None, description="service TOML file read for the other settings")
    rig_path: Path = Field(default=DEFAULT_RIG, description="rig TOML (deploy/rigs/*.toml)")
    backend: Literal["sim", "nidaqmx"] = "sim"
    host: str = Field(default="127.0.0.1", description="bind address; 127.0.0.1 unless told otherwise")
    port: Annotated[int, Field(ge=0, le=65535)] = 8000
    estop_port: Annotated[int, Field(ge=0, le=65535)] | None = Field(
        default=None, description="the e-stop listener's port (default: port + 1; 0: any free port)"
    )
    estop_allow_origins: list[str] | None = Field(
        default=None,
        description="origins whose pages may call the e-stop listener (default: the main port's, "
        "as http://127.0.0.1, http://localhost and http://<host>)",
    )
    state_dir: Path = Field(default=Path("state"), description="journal, generated token")
    sim_speed: Annotated[float, Field(gt=0.0, le=1000.0, allow_inf_nan=False)] = Field(
        default=1.0, description="simulator: device seconds per wall second (1.0 = real time, as on the card)"
    )
    grpc: str | None = Field(default=None, description="nidaqmx over NI's gRPC device server, host:port")
    grpc_ca: Path | None = Field(default=None, description="TLS to the device server: the CA that signed its cert")
    grpc_cert: Path | None = Field(default=None, description="mutual TLS: this service's client certificate")
    grpc_key: Path | None = Field(default=None, description="mutual TLS: this service's client private key")
    grpc_take_over: bool = Field(
        default=False, description="take the card from an owner that cannot be proven gone (logged); a flag"
    )
    tokens: list[TokenConfig] = Field(default_factory=list)
    api_token: SecretStr | None = Field(
        default=None, description=f"DAQCTL_API_TOKEN: one operator token, at least {MIN_TOKEN_LENGTH} characters"
    )
    max_body_bytes: Annotated[int, Field(ge=1024, le=64 * 1024 * 1024)] = 2 * 1024 * 1024
    max_queue: Annotated[int, Field(ge=1, le=100_000)] = 1000
    max_sequence_s: Annotated[float, Field(gt=0.0, le=24 * 3600.0)] = 3600.0
    max_segments: Annotated[int, Field(ge=100, le=100_000_000)] = 1_000_000
    cancel_wait_s: Annotated[float, Field(ge=0.0, le=120.0)] = 5.0
    estop_zero_wait_s: Annotated[float, Field(gt=0.0, le=10.0)] = Field(
        default=0.5, description="longest an e-stop waits for the abort and 0 V write before answering outputs unknown"
    )
    step_table: Path | None = Field(default=None, description="trajectory step table CSV (default: the rig's)")
    position_timeout_s: Annotated[float, Field(gt=0.0, le=600.0)] = Field(
        default=5.0, description="closed loop: how long to wait for a fresh POST /positions"
    )
    positions: Literal["auto", "posted"] = Field(
        default="auto", description="closed loops: auto = the simulator's camera if any, else POST /positions"
    )
    sse_keepalive_s: Annotated[float, Field(gt=0.0, le=300.0)] = 15.0
    sse_max_stream_s: Annotated[float, Field(gt=0.0, le=24 * 3600.0)] = Field(
        default=3600.0, description="an event stream ends after this long; the client reconnects with Last-Event-ID"
    )
    log_level: Literal["debug", "info", "warning", "error"] = "info"
    log_format: LogFormat = Field(
        default="auto",
        description="logs on stderr: text lines on a terminal, JSON lines otherwise and under systemd (auto)",
    )
    journal_keep_days: Annotated[float, Field(gt=0.0, le=36500.0, allow_inf_nan=False)] = Field(
        default=90.0, description="finished jobs that finished longer ago than this are deleted from the journal"
    )
    journal_keep_jobs: Annotated[int, Field(ge=1, le=100_000_000)] = Field(
        default=100_000, description="beyond the newest this many finished jobs, older ones are deleted"
    )
    journal_prune_every_s: Annotated[float, Field(ge=60.0, le=7 * 86400.0, allow_inf_nan=False)] = Field(
        default=3600.0, description="how often the service prunes the journal (first a minute after it starts)"
    )

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        """Drop ``None`` from the values passed in, and read the TOML file they (or the env) name."""
        given: dict[str, object] = {}
        if isinstance(init_settings, InitSettingsSource):
            given = {k: v for k, v in init_settings.init_kwargs.items() if v is not None}
            if "config_path" in given:  # the CLI's name for --config
                given["config"] = given.pop("config_path")
        init = InitSettingsSource(settings_cls, init_kwargs=given)
        path = given.get("config") or os.environ.get("DAQCTL_CONFIG")
        sources: list[PydanticBaseSettingsSource] = [init, env_settings]
        if path:
            p = Path(str(path))
            if not p.is_file():
                raise ConfigError(f"{p}: service config not found", code="config.io")
            sources.append(TomlConfigSettingsSource(settings_cls, toml_file=p))
        return tuple(sources)

    def grpc_link(self) -> GrpcLink | None:
        """The link to the device server with its TLS files, or ``None`` (local NI-DAQmx or the simulator)."""
        if self.grpc is None:
            return None
        if (self.grpc_cert is None) != (self.grpc_key is None) or (self.grpc_cert and self.grpc_ca is None):
            raise ConfigError("grpc_cert and grpc_key go together, and need grpc_ca", code="config.tls")
        tls = GrpcTls(self.grpc_ca, self.grpc_cert, self.grpc_key) if self.grpc_ca is not None else None
        return GrpcLink(self.grpc, tls=tls)

    @field_validator("api_token")
    @classmethod
    def _api_token_long_enough(cls, v: SecretStr | None) -> SecretStr | None:
        if v is None or not v.get_secret_value():
            return None  # not set (an empty variable is not a token)
        if len(v.get_secret_value()) < MIN_TOKEN_LENGTH:
            raise ValueError(
                f"DAQCTL_API_TOKEN must be at least {MIN_TOKEN_LENGTH} characters, like a configured token "
                f"(a short one can be guessed); make one with: "
                'python -c "import secrets; print(secrets.token_urlsafe(32))"'
            )
        return v

    def resolved_estop_port(self) -> int:
        """The e-stop listener's port: ``estop_port``, else the main port + 1 (any free port if that is 0)."""
        if self.estop_port is not None:
            return self.estop_port
        return self.port + 1 if 0 < self.port < 65535 else 0

    def token_triples(self) -> list[tuple[str, Literal["viewer", "camera", "operator"], str]]:
        """Every configured token as ``(name, role, secret)``."""
        out: list[tuple[str, Literal["viewer", "camera", "operator"], str]] = [
            (t.name, t.role, t.token.get_secret_value()) for t in self.tokens
        ]
        if self.api_token is not None and self.api_token.get_secret_value():
            out.append(("api-token", "operator", self.api_token.get_secret_value()))
        return out
