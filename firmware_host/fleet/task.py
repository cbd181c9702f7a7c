"""One input file end to end, the unit of work a Dask worker runs: fetch, replay, tables,
Parquet partitions, done-marker. Pure of the cluster: it runs the same in a test's process.

The replay is the one of ``midspan replay`` (:func:`_replay_one`, ``reprocess_file``): the same
time sync and fusion as the live box, so re-processing is not a second fusion. In best mode
(the default) the tables are built from the stream it makes, as it makes it
(:class:`~firmware_host.fleet.tables.TableBuilder` as its sink; the source's ``/health`` in
the same pass over the file), and no MCAP is written to be read back; exact mode runs the
live processor into an MCAP and the tables are read from it as ``midspan inspect`` would.
"""
from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path

from ..errors import MidspanError
from .sources import Source, fetch, is_complete
from .store import mark_done, source_key, write_partitions
from .tables import TABLES, TableBuilder, recording_info, tables_from_replay


class TaskError(MidspanError):
    """One input could not be re-processed: the message names the input and the reason."""


def _replay_one(in_path: str, out_path: str | None, *, config: str | None = None, mode: str = "best",
                sink=None) -> list[str]:
    """Re-run ``in_path``'s raw channels through the replay path: the one call into it,
    ``midspan replay``'s own (``best``: the offline estimate from the whole file, into ``sink``
    and, given ``out_path``, an MCAP; ``exact``: the live stream again into ``out_path``;
    docs/reprocess.md). Returns the re-processing's warnings."""
    from ..reprocess import reprocess_file

    return reprocess_file(in_path, out_path, config=config, mode=mode, sink=sink).warnings


def process_one(source: dict, out_dir: str, *, config_text: str | None = None, decimate: int = 1,
                window_s: float = 60.0, options: dict | None = None, mode: str = "best") -> dict:
    """Re-process one input (a :class:`Source` as a dict) into ``out_dir``'s tables and mark it
    done; the record of what it wrote. Any failure is a :class:`TaskError` naming the input."""
    src = Source(**source)
    out = Path(out_dir)
    work = tempfile.mkdtemp(prefix="midspan-fleet-")
    t0, c0 = time.monotonic(), time.thread_time()
    local = None
    try:
        try:
            local = fetch(src, work, options)
            complete = is_complete(local)
            info = recording_info(local, src.box_hint)
            config = None
            if config_text is not None:
                config = os.path.join(work, "config.toml")
                Path(config).write_text(config_text)
            if mode == "best":
                builder = TableBuilder(info, decimate=decimate, window_s=window_s)
                said = _replay_one(local, None, config=config, mode=mode, sink=builder)
                t_replay = time.monotonic() - t0
                tables = builder.tables()
            else:
                replayed = os.path.join(work, "replay.mcap")
                said = _replay_one(local, replayed, config=config, mode=mode)
                t_replay = time.monotonic() - t0
                tables = tables_from_replay(replayed, info, decimate=decimate, window_s=window_s, source=local)
            stem = f"{Path(src.url).stem}-{source_key(src.url)}"
            files = [f for name in TABLES for f in write_partitions(out, name, tables[name], stem)]
        except MidspanError as exc:
            # said of the input once: the message may name the file (the local copy's path
            # is the input's own for a local file) already
            text = str(exc)
            for named in (src.url, local):
                if named and text.startswith(f"{named}: "):
                    text = text[len(named) + 2:]
                    break
            raise TaskError(f"{src.url}: {text}") from None
        except OSError as exc:  # a full output disk, a folder that cannot be written
            where = f" ({exc.filename})" if exc.filename else ""
            raise TaskError(f"{src.url}: {exc.strerror or exc}{where}") from None
        t = tables["state"].column("t_gps_ns")
        record = {
            "box": info.box_id, "cut": not complete, "files": files,
            "warnings": [*info.warnings, *said],
            "days": sorted(set(tables["windows"].column("day").to_pylist())),
            "rows": {name: tables[name].num_rows for name in TABLES},
            "data_s": (t[-1].as_py() - t[0].as_py()) / 1e9 if len(t) > 1 else 0.0,
            "replay_s": t_replay, "wall_s": time.monotonic() - t0, "worker_pid": os.getpid(),
            # this thread's CPU, not the process's: a worker's event loop runs beside the task
            "cpu_s": time.thread_time() - c0,
            "finished_t_unix_ns": time.time_ns(),
        }
        mark_done(out, src, record)
        return {"url": src.url, **record}
    finally:
        shutil.rmtree(work, ignore_errors=True)
