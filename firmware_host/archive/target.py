"""Where the archive is, and the object layout that ``fleet reprocess`` reads (the contract).

Layout, for both kinds of target::

    <prefix>/<box_id>/<YYYY-MM-DD>/<recording>.mcap
    <prefix>/<box_id>/<YYYY-MM-DD>/manifest.json

``YYYY-MM-DD`` is the UTC day the recording starts (the ``YYYYMMDDTHHMMSSZ``
stamp in its name; the file's mtime for a name without one).

``s3://bucket/prefix`` goes through s3fs (AWS, or MinIO/Ceph with
``archive.endpoint_url``); ``file:///mnt/archive/prefix`` (or a plain path) is a
mounted folder through fsspec's local filesystem.
"""
from __future__ import annotations

import datetime as _dt
import os
import re
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

from . import ArchiveError
from .credentials import Credentials

_STAMP = re.compile(r"-(\d{8})T\d{6}Z-")


@dataclass(frozen=True)
class Target:
    """A parsed ``archive.url``: ``kind`` is ``s3`` or ``file``; ``root`` is ``bucket/prefix``
    (s3) or an absolute folder (file), without a trailing slash."""

    kind: str
    root: str
    endpoint_url: str = ""
    region: str = ""

    @classmethod
    def parse(cls, url: str, endpoint_url: str = "", region: str = "") -> "Target":
        u = url.strip()
        if not u:
            raise ArchiveError("archive.url is empty: give s3://bucket/prefix or file:///folder")
        try:
            parts = urlsplit(u)
        except ValueError as exc:  # an unclosed [IPv6 bracket
            raise ArchiveError(f"archive.url = {url!r} is not a URL ({exc}): give s3://bucket/prefix "
                               f"or file:///folder") from None
        if parts.username or parts.password or "@" in parts.netloc:
            # s3://KEY:SECRET@bucket would put the secret in the configuration
            raise ArchiveError(f"archive.url must not hold credentials (user:secret@); use "
                               f"archive.credentials_file: {parts.scheme}://<hidden>@{parts.hostname or ''}...")
        if parts.scheme == "s3":
            bucket, prefix = parts.netloc, parts.path.strip("/")
            if not re.fullmatch(r"[a-z0-9][a-z0-9.-]{1,61}[a-z0-9]", bucket):
                raise ArchiveError(f"archive.url = {url!r}: {bucket!r} is not an S3 bucket name "
                                   f"(3-63 lower-case letters, digits, '.' or '-')")
            return cls("s3", f"{bucket}/{prefix}" if prefix else bucket, endpoint_url, region)
        if parts.scheme in ("file", ""):
            folder = parts.path if parts.scheme == "file" else u
            if parts.scheme == "file" and parts.netloc not in ("", "localhost"):
                raise ArchiveError(f"archive.url = {url!r}: a file:// URL names no host (file:///folder)")
            if not os.path.isabs(folder):
                raise ArchiveError(f"archive.url = {url!r}: a folder target must be an absolute path")
            return cls("file", folder.rstrip("/") or "/", endpoint_url, region)
        raise ArchiveError(f"archive.url = {url!r}: scheme {parts.scheme!r} is not s3:// or file://")

    @property
    def bucket(self) -> str:
        return self.root.split("/", 1)[0]

    def day_dir(self, box_id: str, day: str) -> str:
        return f"{self.root}/{box_id}/{day}"

    def object_path(self, box_id: str, recording: Path) -> str:
        return f"{self.day_dir(box_id, recording_day(recording))}/{recording.name}"

    def manifest_path(self, box_id: str, day: str) -> str:
        return f"{self.day_dir(box_id, day)}/manifest.json"

    def url_of(self, path: str) -> str:
        """The URL a reader opens (``s3://bucket/key`` or ``file:///folder/...``)."""
        return f"s3://{path}" if self.kind == "s3" else f"file://{path}"

    def filesystem(self, credentials: Credentials | None, *, connect_timeout_s: float = 10.0,
                   read_timeout_s: float = 60.0, retries: int = 2):
        """The fsspec filesystem: s3fs with these credentials and endpoint, or the local one.

        s3fs's own retries are kept few (``retries``): the uploader retries a failed part
        itself, with its back-off, so a dead link is reported within seconds, not minutes.
        """
        import fsspec

        if self.kind == "file":
            return fsspec.filesystem("file", auto_mkdir=True)
        if credentials is None:
            raise ArchiveError("archive.credentials_file is empty: an s3:// target needs a key and secret")
        client_kwargs = {}
        if self.endpoint_url:
            client_kwargs["endpoint_url"] = self.endpoint_url
        if self.region:
            client_kwargs["region_name"] = self.region
        fs = fsspec.filesystem(
            "s3", skip_instance_cache=True, client_kwargs=client_kwargs,
            config_kwargs={"connect_timeout": connect_timeout_s, "read_timeout": read_timeout_s,
                           "retries": {"max_attempts": 1, "mode": "standard"}},
            **credentials.storage_options())
        fs.retries = retries  # S3FileSystem's documented class attribute (default 5)
        return fs


def recording_day(recording: Path) -> str:
    """UTC day ``YYYY-MM-DD`` a recording starts: from its name's stamp, else its mtime."""
    m = _STAMP.search(recording.name)
    if m:
        d = m.group(1)
        return f"{d[:4]}-{d[4:6]}-{d[6:]}"
    try:
        t = recording.stat().st_mtime
    except OSError:
        t = 0.0
    return _dt.datetime.fromtimestamp(t, _dt.timezone.utc).strftime("%Y-%m-%d")


def recording_start_utc_ns(recording: Path) -> int | None:
    """UTC Unix ns of the stamp in a recording's name (its first message), or None."""
    m = re.search(r"-(\d{8}T\d{6}Z)-", recording.name)
    if not m:
        return None
    t = _dt.datetime.strptime(m.group(1), "%Y%m%dT%H%M%SZ").replace(tzinfo=_dt.timezone.utc)
    return int(t.timestamp()) * 1_000_000_000
