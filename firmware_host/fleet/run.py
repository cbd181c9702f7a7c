"""``midspan fleet reprocess``: the inputs listed, the finished ones skipped, the rest run on
a Dask cluster (a ``LocalCluster`` of worker processes, one thread each, unless a
scheduler's address is given), each task retried on failure, and one run report written.

A task that still fails is reported with its input and reason; the others go on. A worker
that dies mid-task (killed, out of memory) costs the scheduler that attempt: it runs the
task again on another worker (Dask's ``allowed-failures``) and the run goes on.
"""
from __future__ import annotations

import datetime as dt
import itertools
import logging
import time
from contextlib import ExitStack
from pathlib import Path

from ..errors import MidspanError
from .sources import Source, list_sources
from .store import is_done, source_key, write_json
from .task import process_one

DEFAULT_RETRIES = 2

# The LocalCluster's own settings (a real cluster's workers and scheduler keep theirs;
# docs/fleet.md gives these as the environment to start them with). Dask's defaults suit
# short tasks watched on a dashboard; a task here is a whole file, seconds to minutes of
# Python that holds the GIL. The worker's statistical profiler (it takes the GIL every 10 ms to
# walk the task's stack), the event loops' tick monitors (every 20 ms in the scheduler, the
# nannies and the workers) and the nannies' memory monitor (every 100 ms) cost 3 % of a core per
# idle process, and over runs of 4 files on 1 and 2 workers (this 2-core machine, loaded) took
# 10-29 % of the tasks' own CPU in the workers and 7-19 % in the client's process (scheduler,
# nannies) beside them; at these intervals, 0.4-0.7 % idle, 2-5 % and 3-5 % (the benchmark,
# benchmarks/fleet_throughput.py, prints the last two). A blocked loop, a system metric or a
# worker's memory is still seen within 2 s.
LOCAL_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.worker.memory.monitor-interval": "1s",
}


def local_cluster(workers: int, **kw):
    """A ``LocalCluster`` of ``workers`` processes of one thread each, with the fleet's settings
    (:data:`LOCAL_CLUSTER_CONFIG`, handed to the worker processes as they are spawned, and
    again when a nanny restarts one)."""
    import dask
    from dask.distributed import LocalCluster

    with dask.config.set(LOCAL_CLUSTER_CONFIG):
        # processes, not threads: the replay is Python and numba code that holds the GIL
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                            silence_logs=logging.ERROR, **kw)


def _quiet_task_errors(record: logging.LogRecord) -> bool:
    """False for distributed's "Compute Failed" log of a file that failed as a :class:`TaskError`:
    the run reports it, one line with the file and the reason; its traceback on stderr (once per
    attempt) said nothing more. Any other failure is still logged."""
    return not (record.msg.startswith("Compute Failed") if isinstance(record.msg, str) else False) \
        or not any(isinstance(a, str) and a.startswith("TaskError(") for a in (record.args or ()))


class QuietTaskErrors:
    """A worker plugin (distributed's ``setup(worker)`` protocol) that puts
    :func:`_quiet_task_errors` on the worker's logger; registered on the local cluster only (a
    real cluster's logging is its owner's)."""

    name = "midspan-quiet-task-errors"

    def setup(self, worker) -> None:
        logging.getLogger("distributed.worker").addFilter(_quiet_task_errors)


def _client(stack: ExitStack, scheduler: str | None, workers: int):
    from dask.distributed import Client, WorkerPlugin

    if scheduler:
        try:
            return stack.enter_context(Client(scheduler, timeout="20s"))
        except (OSError, TimeoutError) as exc:
            raise MidspanError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
    cluster = stack.enter_context(local_cluster(workers))
    client = stack.enter_context(Client(cluster))
    client.register_plugin(type("QuietTaskErrors", (QuietTaskErrors, WorkerPlugin), {})(), name=QuietTaskErrors.name)
    return client


def reprocess(inputs: list[str] | None, out_dir: str, *, sources: list[Source] | None = None,
              scheduler: str | None = None, workers: int = 2, config: str | None = None, decimate: int = 1,
              window_s: float = 60.0, force: bool = False, retries: int = DEFAULT_RETRIES,
              options: dict | None = None, client=None, mode: str = "best", max_in_flight: int | None = None) -> dict:
    """Re-process ``inputs`` (or the already listed ``sources``) into ``out_dir``; the run report.

    ``client``: a ``dask.distributed.Client`` to use as it is (tests, notebooks).
    ``max_in_flight``: tasks handed to the scheduler at a time (None: :func:`in_flight`'s)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    config_text = None
    if config:
        from ..config import load

        load(config)  # refused here, once, not by every task
        config_text = Path(config).read_text()
    if sources is None:
        sources = list_sources(inputs or [], options)
    started = dt.datetime.now(dt.timezone.utc)
    skipped = [s for s in sources if not force and is_done(out, s)]
    skipped_urls = {s.url for s in skipped}
    # the longest first (Dask runs the highest priority first): the last tasks to start are the
    # short ones, so no worker is left with a whole long file while the others sit idle
    todo = sorted((s for s in sources if s.url not in skipped_urls), key=lambda s: -s.size)
    done: list[dict] = []
    failed: list[dict] = []
    t0 = time.monotonic()
    if todo:
        with ExitStack() as stack:
            client = client or _client(stack, scheduler, workers)
            run_id = started.strftime("%Y%m%dT%H%M%S%f")

            def submit(s: Source):
                return client.submit(process_one, s.as_dict(), str(out.resolve()), config_text=config_text,
                                     decimate=decimate, window_s=window_s, options=options, mode=mode,
                                     retries=retries, key=f"reprocess-{source_key(s.url)}-{run_id}", pure=False,
                                     priority=s.size)

            for src, outcome in _run_bounded(client, submit, todo, max_in_flight):
                if isinstance(outcome, BaseException):
                    failed.append({"url": src.url, "reason": _reason(outcome)})
                else:
                    done.append(outcome)
    report = {
        "started_utc": started.isoformat(), "wall_s": time.monotonic() - t0, "out": str(out),
        "workers": workers if not scheduler else None, "scheduler": scheduler,
        "done": sorted(done, key=lambda r: r["url"]), "skipped": [s.url for s in skipped],
        "failed": sorted(failed, key=lambda r: r["url"]),
        "cut": sorted(r["url"] for r in done if r["cut"]),
        "warnings": {r["url"]: r["warnings"] for r in sorted(done, key=lambda r: r["url"]) if r.get("warnings")},
    }
    for path in (out / "_runs" / f"{started.strftime('%Y%m%dT%H%M%S%fZ')}.json", out / "run-report.json"):
        try:
            write_json(path, report)
        except OSError as exc:  # a full or read-only output: the tables' own failures say the rest
            report.setdefault("report_not_written", []).append(f"{path}: {exc.strerror or exc}")
    return report


# What the scheduler holds at a time. Measured (LocalCluster, 20,000 tasks submitted at once):
# 4 kB per task in the client and the scheduler, and 0.4 ms of their CPU to submit one. A year
# of 50 boxes is 438,000 files: 1.8 GB at once, a few MB in this window; the CPU is the same.
IN_FLIGHT_MIN = 1000


def in_flight(client) -> int:
    """Tasks to keep submitted: enough that no worker waits for the next (4 per thread) and that
    an adaptive cluster sees work queued to scale up for, a bounded number for the scheduler."""
    return max(IN_FLIGHT_MIN, 4 * sum(client.nthreads().values()))


def _run_bounded(client, submit, todo: list[Source], max_in_flight: int | None):
    """``(source, result or exception)`` as each task ends, at most ``max_in_flight`` submitted
    at a time, in ``todo``'s order; a finished task's future is let go (the scheduler and the
    worker forget its result once the client holds it)."""
    from dask.distributed import as_completed

    window = max(1, max_in_flight or in_flight(client))
    waiting = iter(todo)
    futures = {submit(s): s for s in itertools.islice(waiting, window)}
    running = as_completed(list(futures))
    for fut in running:
        src = futures.pop(fut)
        try:
            outcome = fut.result()
        except Exception as exc:  # noqa: BLE001 - any task's failure is reported, the run goes on
            outcome = exc
        fut.release()
        yield src, outcome
        nxt = next(waiting, None)
        if nxt is not None:
            f = submit(nxt)
            futures[f] = nxt
            running.add(f)


def _reason(exc: BaseException) -> str:
    name = type(exc).__name__
    if name == "KilledWorker":
        return f"the worker died every time it ran this file ({exc})"
    text = str(exc)
    return text if isinstance(exc, MidspanError) else f"{name}: {text}"
