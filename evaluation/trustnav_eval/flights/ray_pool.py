"""`--ray ADDRESS`: the same jobs fanned out over an existing Ray cluster.

Each Ray worker process keeps one flight Worker (the reliability runtime and the planner
checkpoints load once per process); rows come back as flights finish. Ray is an optional extra
(`pip install -e 'evaluation[ray]'`). Flights are flown in simulated time, so where a job runs
changes nothing in its row but wall_s.
"""

from __future__ import annotations

from collections.abc import Iterator

from trustnav_eval.flights.loop import FlightSettings
from trustnav_eval.flights.worker import Job


class RayMissing(RuntimeError):
    """--ray was given but Ray is not installed."""


def _remote_fly():
    import ray

    @ray.remote(num_cpus=1)
    def fly(job: Job, settings: FlightSettings, reliability_checkpoint: str | None) -> dict:
        from trustnav_eval.flights import runner

        if runner._WORKER is None:
            runner._init_worker(reliability_checkpoint)
        return runner._WORKER.fly(job, settings)

    return fly


def fly_on_ray(config, jobs: list[Job], settings: FlightSettings) -> Iterator[dict]:
    """Rows of ``jobs`` flown on the cluster at config.ray_address ('local': a local ray.init),
    scheduled by Ray on its CPUs."""
    try:
        import ray
    except ImportError:
        raise RayMissing(
            "--ray needs Ray: pip install -e 'evaluation[ray]' (or pip install ray)"
        ) from None
    started_here = not ray.is_initialized()
    if started_here:
        if config.ray_address == "local":
            ray.init(num_cpus=max(1, config.workers), include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=config.ray_address, log_to_driver=False)
    try:
        fly = _remote_fly()
        pending = [fly.remote(job, settings, config.reliability_checkpoint) for job in jobs]
        while pending:
            finished, pending = ray.wait(pending, num_returns=1)
            for ref in finished:
                yield ray.get(ref)
    finally:
        if started_here:
            ray.shutdown()
