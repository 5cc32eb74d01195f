"""Small helpers the tests share (importable as `testutil`: tests/ is on pytest's pythonpath)."""

import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_port(port: int, timeout: float = 10.0) -> None:
    """Block until something accepts connections on 127.0.0.1:port."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port} after {timeout} s")


def wait_until(predicate, timeout: float = 10.0, interval: float = 0.05) -> bool:
    """Poll ``predicate`` until it is true or ``timeout`` passes; returns its last value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return bool(predicate())


def stop_process(process: subprocess.Popen, timeout: float = 10.0) -> None:
    """Terminate ``process`` if it still runs and reap it; kill it after ``timeout`` seconds."""
    if process.poll() is None:
        process.terminate()
    try:
        process.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


@contextmanager
def start_router() -> Iterator[str]:
    """A zenoh router process (trustnav_bus.router) on a free loopback port, stopped on exit;
    the context value is its endpoint. Behind conftest's router_endpoint (one per test) and the
    module-scoped routers of the modules that share one."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    process = subprocess.Popen([sys.executable, "-m", "trustnav_bus.router", "--listen", endpoint])
    try:
        wait_for_port(port)
        yield endpoint
    finally:
        stop_process(process)


def write_dataset(
    directory: Path,
    shards: Sequence[tuple[str, str, Sequence[Mapping]]],
    *,
    resolution: tuple[int, int],
    horizon: int,
    material_names: Mapping[str, str],
    dt_s: float = 0.1,
) -> Path:
    """A real trustnav dataset on disk (the schema's writer): one uncompressed shard per
    (scene_id, split, samples) in ``shards``, shards/shard-NNNN.npz in order, and the manifest.
    ``resolution`` is (width, height); scene files, where a test needs them, are its own."""
    from trustnav_schemas import dataset

    records = [
        dataset.write_shard(
            directory,
            f"shards/shard-{index:04d}.npz",
            samples,
            scene_id=scene_id,
            scene_index=index,
            split=split,
            resolution=resolution,
            horizon=horizon,
            compress=False,
        )
        for index, (scene_id, split, samples) in enumerate(shards)
    ]
    dataset.write_manifest(
        directory,
        {
            "format": dataset.FORMAT_NAME,
            "format_version": dataset.FORMAT_VERSION,
            "resolution": list(resolution),
            "horizon": horizon,
            "dt_s": dt_s,
            "material_names": dict(material_names),
            "shards": [record.to_json() for record in records],
        },
    )
    return directory
