"""What the archive has shipped and verified, kept in one small file beside the recordings.

``<out_dir>/.midspan-archive.json`` (a name the recorder's ``<prefix>-*.mcap``
retention never matches) holds, per recording name: its size and SHA-256, the
object it goes to, the multipart upload in progress (upload id, part size,
the parts the server acknowledged with their ETags) and, once verified, when.
It also keeps the count of recordings deleted unshipped at the disk floor.

It is rewritten whole after every acknowledged part and every verification,
atomically (a temporary file, fsync, ``os.replace``, fsync of the folder), so a
power cut leaves the old or the new state, never half of one: a restart then
resumes the upload at the first part not acknowledged, and a verified file stays
verified (retention may delete it). Thread-safe: the uploader thread writes,
the recorder's retention and ``/health`` read.
"""
from __future__ import annotations

import json
import logging
import os
import threading
from pathlib import Path

from ..atomic_write import write_bytes_atomic
from . import ArchiveError

STATE_NAME = ".midspan-archive.json"
VERSION = 1
_KEEP_LOST = 20  # the newest losses named in the file and in /health

log = logging.getLogger("midspan.archive")


class ArchiveState:
    def __init__(self, folder: str | os.PathLike) -> None:
        self.path = Path(folder) / STATE_NAME
        self._lock = threading.RLock()
        self.files: dict[str, dict] = {}
        self.lost_unshipped = 0
        self.lost_bytes = 0
        self.lost: list[dict] = []  # {"file", "bytes", "utc_ns"}, newest last
        self._load()

    def _load(self) -> None:
        try:
            text = self.path.read_text("utf-8")
        except FileNotFoundError:
            return
        except OSError as exc:
            raise ArchiveError(f"archive state {self.path}: cannot read it: {exc.strerror or exc}") from None
        try:
            data = json.loads(text)
            if data.get("version") != VERSION:
                raise ValueError(f"version {data.get('version')!r}, expected {VERSION}")
            self.files = {str(k): dict(v) for k, v in data["files"].items()}
            self.lost_unshipped = int(data.get("lost_unshipped", 0))
            self.lost_bytes = int(data.get("lost_bytes", 0))
            self.lost = list(data.get("lost", []))
        except (ValueError, KeyError, TypeError, AttributeError, RecursionError) as exc:
            # (RecursionError: JSON nested past what the parser recurses) written atomically, so not a torn write: someone else's file, or a bad card. Acquisition
            # must go on: keep it for a person under another name and start over (every recording is
            # then uploaded and verified again, to the same objects: nothing is lost, only traffic)
            self.files, self.lost_unshipped, self.lost_bytes, self.lost = {}, 0, 0, []
            kept = self.path.with_name(f"{STATE_NAME}.broken")
            try:
                os.replace(self.path, kept)
            except OSError as err:
                raise ArchiveError(f"archive state {self.path} is not a midspan archive state ({exc}) and "
                                   f"cannot be moved away: {err.strerror or err}") from None
            log.error("archive: %s was not a midspan archive state (%s): kept as %s; every recording "
                      "will be uploaded again", self.path, exc, kept)

    def save(self) -> None:
        with self._lock:
            data = {"version": VERSION, "files": self.files, "lost_unshipped": self.lost_unshipped,
                    "lost_bytes": self.lost_bytes, "lost": self.lost[-_KEEP_LOST:]}
            body = json.dumps(data, indent=1, sort_keys=True).encode()
            write_bytes_atomic(self.path, body, prefix=STATE_NAME + ".", suffix=".tmp", durable=True)

    # ------------------------------------------------------------ queries
    def entry(self, name: str) -> dict | None:
        with self._lock:
            e = self.files.get(name)
            return None if e is None else dict(e)

    def is_verified(self, path: str | os.PathLike) -> bool:
        """True once the recording at ``path`` is stored remotely and verified (retention may delete it)."""
        with self._lock:
            e = self.files.get(Path(path).name)
            return bool(e and e.get("status") == "verified")

    # ------------------------------------------------------------ changes (each saved)
    def update(self, name: str, **fields) -> dict:
        with self._lock:
            e = self.files.setdefault(name, {"status": "pending"})
            e.update(fields)
            self.save()
            return dict(e)

    def forget(self, name: str) -> None:
        with self._lock:
            if self.files.pop(name, None) is not None:
                self.save()

    def note_lost(self, path: str | os.PathLike, size: int, utc_ns: int) -> None:
        """A recording deleted at the disk floor before it was verified remote: counted, named, kept."""
        name = Path(path).name
        with self._lock:
            self.lost_unshipped += 1
            self.lost_bytes += int(size)
            self.lost.append({"file": name, "bytes": int(size), "utc_ns": int(utc_ns)})
            self.lost = self.lost[-_KEEP_LOST:]
            self.files.pop(name, None)
            self.save()
        log.error("archive: %s (%d bytes) deleted at the disk floor before it was shipped: lost "
                  "(%d lost so far)", name, size, self.lost_unshipped)

    def note_deleted_verified(self, path: str | os.PathLike) -> None:
        """Retention deleted a verified recording: its entry goes (the day's manifest says where the
        copy is), so the state stays small on a box that runs for years."""
        self.forget(Path(path).name)
