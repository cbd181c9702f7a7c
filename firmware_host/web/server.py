"""The box's live status page: a read-only aiohttp server in its own thread.

The server has its own thread and its own asyncio event loop, so neither the
acquisition thread nor the processing loop ever runs its code or waits for
it; it reads only what those publish whole: the latest
:class:`~firmware_host.live_state.LiveSnapshot` (``LiveState.latest()``) and
the :class:`~firmware_host.web.feed.WebFeed`. Every route is a GET: nothing
here changes the box (aiohttp answers other methods with 405).

Endpoints (docs/web.md):

- ``/``: the page (``static/index.html``), with ``/static/...`` its script,
  style and the vendored uPlot;
- ``/api/status``: the snapshot, every device's health, the alarms, the
  modes and the recording as one JSON object;
- ``/api/series?since=SEQ``: the recent stream (``web.history_s``), or what
  came after point ``SEQ``;
- ``/api/spectrum``: the spectrum the modes were last found in;
- ``/api/events``: server-sent events, one ``update`` about every
  :data:`UPDATE_S` (status and the new series points), ``spectrum`` when
  the modes are found again.
"""
from __future__ import annotations

import asyncio
import dataclasses
import enum
import logging
import os
import shutil
import threading
import time
from pathlib import Path

import orjson

from .feed import WebFeed, _json

log = logging.getLogger("midspan.web")

STATIC_DIR = Path(__file__).with_name("static")
UPDATE_S = 0.5  # the page's update period: 2 Hz
DISK_EVERY_S = 1.0  # free disk and file sizes are looked up at most this often
RECENT_FILES = 8  # finished recordings listed on the page (newest)


class _ServerLog(logging.LoggerAdapter):
    """aiohttp's server log with a request the client got wrong (a header past aiohttp's 8190
    bytes, a bad Content-Length, not HTTP) in one line: aiohttp logs each with its traceback,
    and a hostile client must not write twenty lines into the journal per request. The
    client has its 400; anything else keeps its traceback."""

    def exception(self, msg, *args, exc_info=True, **kwargs) -> None:  # type: ignore[override]
        from aiohttp.http_exceptions import HttpProcessingError

        if isinstance(exc_info, HttpProcessingError):
            first = str(exc_info.message).strip().splitlines()[0][:200] if exc_info.message else ""
            what = msg.replace("Error handling request", "bad request") % args
            self.logger.info("%s: %d %s", what, exc_info.code, first)
            return
        self.logger.exception(msg, *args, exc_info=exc_info, **kwargs)


def snapshot_dict(snap) -> dict:
    """A :class:`LiveSnapshot` as JSON-ready values: enums by name, alarms as ``/health`` has them.

    Fields that other parts add to the snapshot later (``deflection_m``)
    come along by themselves.
    """
    out = {}
    for f in dataclasses.fields(snap):
        v = getattr(snap, f.name)
        if f.name == "alarms":
            v = v.to_health()
        elif isinstance(v, enum.Enum):
            v = v.value
        out[f.name] = v
    # a JSON number past 2^53 loses its last digits in JavaScript: the epoch exactly, as text
    out["t_gps_ns_str"] = str(snap.t_gps_ns)
    return out


class StatusServer:
    """The status page on ``host:port``; :meth:`start` it, :meth:`stop` it (idempotent).

    ``live`` is the :class:`LiveState` Modbus serves too; ``feed`` what the
    processor publishes for the page; ``recordings_dir`` the recorder's
    folder (its free disk is shown).
    """

    def __init__(self, host: str, port: int, live, feed: WebFeed, recordings_dir: str | os.PathLike, *,
                 box_id: str = "midspan", update_s: float = UPDATE_S) -> None:
        self.host, self.port = host, int(port)
        self.live, self.feed = live, feed
        self.recordings_dir = str(recordings_dir)
        self.box_id = box_id
        self.update_s = float(update_s)
        self.address: tuple[str, int] | None = None  # (host, port) listened on, once started
        self.error: str = ""  # why it is not serving, when it could not start
        self.clients = 0  # event streams open now
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stopping: asyncio.Event | None = None
        self._disk: tuple[float, dict] = (-1e9, {})

    # ------------------------------------------------------------ life cycle
    def start(self, timeout_s: float = 10.0) -> bool:
        """Listen; True once serving. A port already taken (or any other reason it cannot
        listen) is logged as a warning and returns False: the box goes on without the page."""
        ready = threading.Event()
        self._thread = threading.Thread(target=self._serve, args=(ready,), name="midspan-web", daemon=True)
        self._thread.start()
        if not ready.wait(timeout_s):
            self.error = f"did not start listening within {timeout_s:g} s"
        if self.address is None:
            log.warning("status page: cannot listen on %s:%d: %s; the box goes on without the page",
                        self.host, self.port, self.error)
            return False
        return True

    @property
    def url(self) -> str | None:
        if self.address is None:
            return None
        host = self.address[0]
        return f"http://{'[' + host + ']' if ':' in host else host}:{self.address[1]}/"

    def stop(self, timeout_s: float = 2.0) -> None:
        loop, stopping = self._loop, self._stopping
        if loop is not None and stopping is not None and loop.is_running():
            loop.call_soon_threadsafe(stopping.set)
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def _serve(self, ready: threading.Event) -> None:
        from aiohttp import web

        loop = asyncio.new_event_loop()
        self._loop = loop
        asyncio.set_event_loop(loop)

        async def main() -> None:
            self._stopping = asyncio.Event()
            runner = web.AppRunner(self._app(web), access_log=None, handle_signals=False,
                                   logger=_ServerLog(logging.getLogger("aiohttp.server"), {}))
            await runner.setup()
            try:
                site = web.TCPSite(runner, self.host, self.port, reuse_address=True)
                await site.start()
            except OSError as exc:
                self.error = exc.strerror or str(exc)
                await runner.cleanup()
                ready.set()
                return
            # (the port actually bound: the configured one, or the one port 0 got)
            self.address = (self.host, int(runner.addresses[0][1]))
            ready.set()
            try:
                await self._stopping.wait()
            finally:
                await runner.cleanup()

        try:
            loop.run_until_complete(main())
        except Exception as exc:  # noqa: BLE001 - the page is not worth the acquisition
            self.error = str(exc)
            log.exception("status page stopped")
        finally:
            ready.set()
            loop.close()

    # ------------------------------------------------------------ the app
    def _app(self, web):
        app = web.Application()
        app.router.add_get("/", self._index)
        app.router.add_get("/api/status", self._status)
        app.router.add_get("/api/series", self._series)
        app.router.add_get("/api/spectrum", self._spectrum)
        app.router.add_get("/api/events", self._events)
        app.router.add_static("/static/", STATIC_DIR, show_index=False, follow_symlinks=False)
        self._web = web
        return app

    def _json_response(self, body: bytes):
        return self._web.Response(body=body, content_type="application/json",
                                  headers={"Cache-Control": "no-store"})

    async def _index(self, request):
        return self._web.FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-store"})

    async def _status(self, request):
        return self._json_response(self.status_json())

    async def _series(self, request):
        since = request.query.get("since", "0")
        try:
            seq = int(since)
            if seq < 0:
                raise ValueError
        except ValueError:
            raise self._web.HTTPBadRequest(
                text=f"/api/series: since={since!r} is not allowed: a whole number >= 0 "
                     f"(the seq of the last point the client has)") from None
        return self._json_response(self.feed.series.as_json(seq))

    async def _spectrum(self, request):
        return self._json_response(self.feed.spectrum_json())

    async def _events(self, request):
        """Server-sent events: ``update`` every ``update_s``, ``spectrum`` when it changes."""
        resp = self._web.StreamResponse(headers={"Content-Type": "text/event-stream",
                                                 "Cache-Control": "no-store", "X-Accel-Buffering": "no"})
        await resp.prepare(request)
        seq = 0
        spectrum = None
        self.clients += 1
        try:
            while not self._stopping.is_set():
                sp = self.feed.spectrum_json()
                if sp is not spectrum:
                    spectrum = sp
                    await resp.write(b"event: spectrum\ndata: " + sp + b"\n\n")
                series = self.feed.series
                seq_now = series.seq
                body = b'{"status":' + self.status_json() + b',"series":' + series.as_json(seq) + b"}"
                seq = seq_now
                await resp.write(b"event: update\ndata: " + body + b"\n\n")
                try:
                    await asyncio.wait_for(self._stopping.wait(), self.update_s)
                except asyncio.TimeoutError:
                    pass
        except (ConnectionResetError, asyncio.CancelledError):
            pass
        finally:
            self.clients -= 1
        return resp

    # ------------------------------------------------------------ what is shown
    def status_json(self) -> bytes:
        """Everything ``/api/status`` answers, as JSON bytes."""
        devices, state = self.feed.devices_json()
        snap = self.live.latest()
        body = {
            "box_id": self.box_id,
            "history_s": self.feed.series.history_s,
            "state": state,
            "snapshot": snapshot_dict(snap),
            "devices": orjson.Fragment(devices),
            "health": orjson.Fragment(self.feed.health_json()),
            "modes": orjson.Fragment(self.feed.modes_json()),
            "recording": self._recording(),
            "clients": self.clients,
        }
        return _json(body)

    def _recording(self) -> dict:
        """The open file and the newest finished ones, their sizes and the free disk (looked up
        at most once a second: the page need not stat the card at every update)."""
        current, finished = self.feed.recording()
        t, cached = self._disk
        if time.monotonic() - t < DISK_EVERY_S and cached.get("_key") == (current, len(finished)):
            return cached["value"]

        def size(path: str | None) -> int | None:
            try:
                return None if path is None else os.stat(path).st_size
            except OSError:  # rotated away or deleted by retention since it was published
                return None

        try:
            du = shutil.disk_usage(self.recordings_dir)
            free, total = int(du.free), int(du.total)
        except OSError:
            free = total = None
        value = {"dir": self.recordings_dir, "free_bytes": free, "total_bytes": total,
                 "current": None if current is None else {"path": current, "bytes": size(current)},
                 "finished": [{"path": p, "bytes": size(p)} for p in reversed(finished[-RECENT_FILES:])],
                 "finished_count": len(finished)}
        self._disk = (time.monotonic(), {"_key": (current, len(finished)), "value": value})
        return value
