"""Settings for the bus and for services: one object from defaults, a file, the environment and flags.

Precedence, highest first: explicit overrides (command-line flags) > environment (TRUSTNAV_…) >
config file (JSON or TOML) > defaults. Errors name the file and the field.
"""

import json
import os
import re
import socket
import tomllib
from contextvars import ContextVar
from pathlib import Path
from typing import Any, Literal, Self

from pydantic import Field, ValidationError, field_validator
from pydantic.fields import FieldInfo
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict

from trustnav_schemas.keys import check_name

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"

#: zenoh's locator form, <protocol>/<address>[?<metadata>][#<config>]
_ENDPOINT = re.compile(r"[A-Za-z][A-Za-z0-9+.-]*/[^?#\s]+(\?[^#]*)?(#.*)?")

_config_file_data: ContextVar[dict[str, Any] | None] = ContextVar("_config_file_data", default=None)


class SettingsError(ValueError):
    """A settings file or value that cannot be used; the message names it."""


def zenoh_error_text(error: Exception) -> str:
    """A zenoh error as one line: its message and position, without the Rust source locations."""
    text = re.sub(r" at \S+\.rs:\d+\.?", "", str(error))
    inner = re.search(r'msg: "(.*?)"(?:, location|\s*\})', text)
    if inner:
        return inner.group(1)
    position = re.search(r"-->\s*(\d+:\d+)", text)
    message = [line.strip()[2:] for line in text.splitlines() if line.strip().startswith("= ")]
    if message:
        return message[0] + (f" (at line:column {position.group(1)})" if position else "")
    return " ".join(line.strip() for line in text.splitlines() if line.strip())


def _default_instance() -> str:
    host = re.sub(r"[^A-Za-z0-9_\-]", "-", socket.gethostname()) or "host"
    return f"{host}-{os.getpid()}"


class BusSettings(BaseSettings):
    """How a process joins the zenoh bus. Environment: TRUSTNAV_BUS_<FIELD> (lists as JSON)."""

    model_config = SettingsConfigDict(env_prefix="TRUSTNAV_BUS_", extra="forbid")

    mode: Literal["peer", "client", "router"] = Field(
        default="peer",
        description="zenoh mode: peers talk directly once the router introduced them",
    )
    connect: list[str] = Field(
        default_factory=lambda: [DEFAULT_ROUTER], description="endpoints to connect to"
    )
    listen: list[str] = Field(
        default_factory=lambda: ["tcp/127.0.0.1:0"],
        description="endpoints to listen on (loopback by default; open them for other hosts explicitly)",
    )
    namespaces: list[str] = Field(
        default_factory=lambda: ["uav1"], min_length=1, description="vehicle namespaces served"
    )
    instance: str = Field(
        default_factory=_default_instance, description="instance id, unique per running service"
    )
    multicast_scouting: bool = Field(
        default=False, description="UDP multicast discovery (off: the router introduces peers)"
    )
    zenoh_config: Path | None = Field(
        default=None, description="a zenoh JSON5 config file applied first"
    )
    status_period_s: float = Field(default=1.0, gt=0, le=60, description="[s] ServiceStatus period")
    shared_memory: bool = Field(
        default=True,
        description="zenoh shared memory between processes of one host: large payloads are "
        "published from this node's pool and cross without the TCP copies (off: TCP only)",
    )
    shm_pool_mib: int = Field(
        default=64,
        ge=1,
        le=4096,
        description="[MiB] this node's shared-memory pool for large payloads, created on the "
        "first one; when it is full (receivers still hold its buffers) payloads go as bytes",
    )

    @field_validator("namespaces")
    @classmethod
    def _check_namespaces(cls, value: list[str]) -> list[str]:
        for namespace in value:
            check_name("namespace", namespace)
        if len(set(value)) != len(value):
            raise ValueError(f"duplicate namespaces in {value}")
        return value

    @field_validator("connect", "listen")
    @classmethod
    def _check_endpoints(cls, value: list[str]) -> list[str]:
        bad = [e for e in value if not _ENDPOINT.fullmatch(e)]
        if bad:
            raise ValueError(
                f"endpoint(s) {bad} not of the form <protocol>/<address>, e.g. {DEFAULT_ROUTER}"
            )
        return value

    @field_validator("instance")
    @classmethod
    def _check_instance(cls, value: str) -> str:
        return check_name("instance", value)

    @classmethod
    def from_flags(cls, **overrides: Any) -> Self:
        """Settings from the environment and ``overrides`` (a command's flags); SettingsError
        names each field that is wrong, on one line."""
        try:
            return cls(**overrides)
        except ValidationError as error:
            raise SettingsError(f"invalid bus settings: {validation_problems(error)}") from None

    def zenoh(self):  # -> zenoh.Config, imported lazily so settings work without a session
        """The zenoh Config these settings describe."""
        import zenoh

        if self.zenoh_config is not None:
            if not self.zenoh_config.is_file():
                raise SettingsError(f"zenoh config file {self.zenoh_config} does not exist")
            try:
                config = zenoh.Config.from_file(str(self.zenoh_config))
            except Exception as error:
                raise SettingsError(
                    f"zenoh config file {self.zenoh_config}: {zenoh_error_text(error)}"
                ) from None
        else:
            config = zenoh.Config()
        try:
            config.insert_json5("mode", json.dumps(self.mode))
            config.insert_json5("connect/endpoints", json.dumps(self.connect))
            config.insert_json5("listen/endpoints", json.dumps(self.listen))
            config.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
            config.insert_json5("transport/shared_memory/enabled", json.dumps(self.shared_memory))
        except zenoh.ZError as error:
            raise SettingsError(
                f"zenoh refuses these bus settings: {zenoh_error_text(error)}"
            ) from None
        return config


class _ConfigFileSource(PydanticBaseSettingsSource):
    """The parsed config file of the current `load_settings` call, below the environment."""

    def get_field_value(self, field: FieldInfo, field_name: str) -> tuple[Any, str, bool]:
        data = _config_file_data.get() or {}
        return data.get(field_name), field_name, False

    def __call__(self) -> dict[str, Any]:
        return dict(_config_file_data.get() or {})


class ServiceSettings(BaseSettings):
    """Base of every service's settings: the bus plus the service's own validated fields.

    Subclasses set ``model_config = SettingsConfigDict(env_prefix="TRUSTNAV_<SERVICE>_", ...)``.
    """

    model_config = SettingsConfigDict(extra="forbid", env_nested_delimiter="__")

    bus: BusSettings = Field(default_factory=BusSettings, description="how to join the bus")

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        return init_settings, env_settings, _ConfigFileSource(settings_cls)

    @classmethod
    def load(cls, config_file: Path | None = None, **overrides: Any) -> Self:
        """Settings from ``config_file`` (JSON or TOML), the environment and ``overrides``.

        Overrides whose value is None are ignored, so unset command-line flags fall through.
        A key ``bus`` in overrides is merged into the file's bus section, not replacing it.
        """
        data = read_config_file(config_file) if config_file is not None else {}
        overrides = {k: v for k, v in overrides.items() if v is not None}
        if "bus" in overrides:
            bus = dict(data.get("bus") or {})
            bus.update({k: v for k, v in overrides.pop("bus").items() if v is not None})
            data["bus"] = bus
        token = _config_file_data.set(data)
        try:
            return cls(**overrides)
        except ValidationError as error:
            where = f" (config file {config_file})" if config_file else ""
            raise SettingsError(
                f"invalid {cls.__name__}{where}: {validation_problems(error)}"
            ) from None
        finally:
            _config_file_data.reset(token)


def validation_problems(error: ValidationError, limit: int = 5) -> str:
    """A pydantic ValidationError on one line: ``field.path: message`` for the first ``limit``."""
    problems = [
        f"{'.'.join(str(p) for p in e['loc']) or 'value'}: {e['msg'].removeprefix('Value error, ')}"
        for e in error.errors()[:limit]
    ]
    more = error.error_count() - limit
    return "; ".join(problems) + (f"; and {more} more" if more > 0 else "")


def read_config_file(path: Path) -> dict[str, Any]:
    """A JSON (.json) or TOML (.toml) settings file as a dict; SettingsError names what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise SettingsError(f"config file {path} does not exist")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as error:
        raise SettingsError(f"config file {path} cannot be read as text: {error}") from None
    try:
        if path.suffix == ".toml":
            data = tomllib.loads(text)
        elif path.suffix == ".json":
            data = json.loads(text)
        else:
            raise SettingsError(f"config file {path}: use .json or .toml")
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as error:
        raise SettingsError(
            f"config file {path} is not valid {path.suffix[1:].upper()}: {error}"
        ) from None
    if not isinstance(data, dict):
        raise SettingsError(f"config file {path} must hold an object/table at the top level")
    return data
