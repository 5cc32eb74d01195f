"""`trustnav up`: a zenoh router and the configured services as separate OS processes.

Restarts a crashed process with exponential backoff and says so; on Ctrl-C or SIGTERM stops every
child (SIGTERM, then SIGKILL after a grace period) so no orphan is left. Children also get
PR_SET_PDEATHSIG, so they die with a launcher that was killed outright.
"""

import contextlib
import ctypes
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from trustnav_bus.settings import (
    DEFAULT_ROUTER,
    SettingsError,
    read_config_file,
    validation_problems,
)

log = logging.getLogger(__name__)

_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """Runs in the child between fork and exec (Linux): SIGTERM when the launcher dies."""
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


class ServiceEntry(BaseModel):
    """One process to supervise: a named trustnav service, or any command."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(description="service name (`trustnav service NAME`) or a label for `command`")
    args: list[str] = Field(
        default_factory=list, description="extra arguments for `trustnav service NAME`"
    )
    command: list[str] | None = Field(
        default=None, description="run this argv instead of a trustnav service"
    )
    env: dict[str, str] = Field(default_factory=dict, description="extra environment variables")
    restart: bool = Field(default=True, description="restart when it exits")

    def argv(self) -> list[str]:
        if self.command:
            return list(self.command)
        return [sys.executable, "-m", "trustnav", "service", self.name, *self.args]


class RouterEntry(BaseModel):
    model_config = ConfigDict(extra="forbid")

    enabled: bool = True
    listen: list[str] = Field(default_factory=lambda: [DEFAULT_ROUTER])
    config: Path | None = Field(
        default=None, description="zenoh JSON5 config (access control, auth)"
    )


class UpConfig(BaseModel):
    """What `trustnav up` runs (a TOML or JSON file, or built from flags)."""

    model_config = ConfigDict(extra="forbid")

    router: RouterEntry = Field(default_factory=RouterEntry)
    services: list[ServiceEntry] = Field(default_factory=list)
    backoff_initial_s: float = Field(default=0.5, gt=0)
    backoff_max_s: float = Field(default=30.0, gt=0)
    #: a process that ran this long without exiting is healthy again: its backoff resets
    healthy_after_s: float = Field(default=30.0, gt=0)
    stop_grace_s: float = Field(default=3.0, gt=0)

    @model_validator(mode="after")
    def _unique_names(self) -> "UpConfig":
        names = [s.name for s in self.services]
        duplicates = {n for n in names if names.count(n) > 1}
        if duplicates:
            raise ValueError(f"service names must be unique, repeated: {sorted(duplicates)}")
        return self

    @classmethod
    def from_file(cls, path: Path) -> "UpConfig":
        """The config in a TOML or JSON file; SettingsError names the file and the fields."""
        try:
            return cls.model_validate(read_config_file(path))
        except ValidationError as error:
            raise SettingsError(f"config file {path}: {validation_problems(error)}") from None


@dataclass
class ManagedProcess:
    """A supervised child and its restart bookkeeping."""

    name: str
    argv: list[str]
    env: dict[str, str]
    restart: bool
    process: subprocess.Popen | None = None
    started_at: float = 0.0
    restarts: int = 0
    backoff_s: float = 0.0
    next_start: float | None = 0.0
    exit_codes: list[int] = field(default_factory=list)


#: Thread pools of the numeric libraries in each child, unless the caller's environment sets them.
#: The services share the host's cores, and OpenMP / OpenBLAS / MKL would otherwise each start a
#: thread per core in every process (eight processes on a two-core laptop); a service that wants
#: more threads asks for them itself (torch.set_num_threads, ONNX Runtime's intra-op threads,
#: the distance transform's edt_threads).
SHARED_CORE_THREADS = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class Launcher:
    """Starts, watches, restarts and stops a set of processes."""

    def __init__(
        self, config: UpConfig, *, env: dict[str, str] | None = None, log_dir: Path | None = None
    ):
        self.config = config
        self._stop = threading.Event()
        self._log_dir = log_dir
        base_env = dict(os.environ if env is None else env)
        for name, value in SHARED_CORE_THREADS.items():
            base_env.setdefault(name, value)
        self.processes: list[ManagedProcess] = []
        if config.router.enabled:
            argv = [sys.executable, "-m", "trustnav_bus.router"]
            for endpoint in config.router.listen:
                argv += ["--listen", endpoint]
            if config.router.config is not None:
                argv += ["--config", str(config.router.config)]
            self.processes.append(ManagedProcess("router", argv, base_env, True))
        for entry in config.services:
            self.processes.append(
                ManagedProcess(entry.name, entry.argv(), {**base_env, **entry.env}, entry.restart)
            )

    def stop(self) -> None:
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def _spawn(self, managed: ManagedProcess) -> None:
        output = None
        if self._log_dir is not None:
            self._log_dir.mkdir(parents=True, exist_ok=True)
            output = open(self._log_dir / f"{managed.name}.log", "ab")  # noqa: SIM115 - child owns it
        try:
            managed.process = subprocess.Popen(
                managed.argv,
                env=managed.env,
                stdout=output,
                stderr=subprocess.STDOUT if output else None,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
                preexec_fn=_die_with_parent,
            )
        except OSError as error:
            log.error("%s: cannot start %s: %s", managed.name, managed.argv[0], error)
            managed.process = None
            self._schedule_restart(managed, time.monotonic(), code=None)
            return
        finally:
            if output is not None:
                output.close()
        managed.started_at = time.monotonic()
        managed.next_start = None
        log.info("started %s (pid %d)", managed.name, managed.process.pid)

    def _schedule_restart(self, managed: ManagedProcess, now: float, code: int | None) -> None:
        if not managed.restart:
            managed.next_start = None
            return
        if managed.started_at and now - managed.started_at >= self.config.healthy_after_s:
            managed.backoff_s = 0.0
        managed.backoff_s = min(
            self.config.backoff_max_s, max(self.config.backoff_initial_s, managed.backoff_s * 2)
        )
        managed.next_start = now + managed.backoff_s
        managed.restarts += 1
        log.warning(
            "%s exited (code %s); restart #%d in %.1f s",
            managed.name,
            code,
            managed.restarts,
            managed.backoff_s,
        )

    def poll(self) -> None:
        """One supervision step: reap exits, schedule and perform restarts."""
        now = time.monotonic()
        for managed in self.processes:
            if managed.process is not None:
                code = managed.process.poll()
                if code is None:
                    continue
                managed.exit_codes.append(code)
                managed.process = None
                if not managed.restart:
                    log.warning("%s exited (code %s); not restarted", managed.name, code)
                self._schedule_restart(managed, now, code)
            if managed.next_start is not None and now >= managed.next_start and not self.stopping:
                self._spawn(managed)

    def run(self, poll_s: float = 0.1) -> None:
        """Supervise until ``stop()`` (or SIGINT/SIGTERM when run in the main thread)."""
        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                signal.signal(signum, lambda *_: self._stop.set())
        try:
            while not self._stop.is_set():
                self.poll()
                self._stop.wait(poll_s)
        finally:
            self.shutdown()

    def shutdown(self) -> None:
        """SIGTERM every child (services first, router last), SIGKILL what outlives the grace."""
        alive = [m for m in reversed(self.processes) if m.process is not None]
        for managed in alive:
            _signal_group(managed.process, signal.SIGTERM)
        deadline = time.monotonic() + self.config.stop_grace_s
        for managed in alive:
            try:
                managed.process.wait(timeout=max(0.05, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning(
                    "%s did not stop within %.1f s: killed", managed.name, self.config.stop_grace_s
                )
                _signal_group(managed.process, signal.SIGKILL)
                managed.process.wait()
            managed.process = None
        log.info("all processes stopped")


def _signal_group(process: subprocess.Popen, signum: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(process.pid, signum)
