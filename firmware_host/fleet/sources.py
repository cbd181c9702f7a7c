"""The inputs of ``midspan fleet reprocess``: MCAP files in local folders or behind fsspec
URLs (``s3://bucket/prefix``), each with the identity a re-run compares (size and etag
or mtime), and the fetch of one to a local file for the replay."""
from __future__ import annotations

import json
import os
import re
from dataclasses import asdict, dataclass
from pathlib import Path

from ..errors import MidspanError

# The archive's layout (issue 17): <prefix>/<box_id>/<YYYY-MM-DD>/<file>.mcap
_DAY = re.compile(r"^\d{4}-\d{2}-\d{2}$")

# The MCAP file's last 8 bytes are the magic again (MCAP specification, "File Structure":
# Magic, ..., Footer, Magic): a file without them was cut off before the writer closed it.
MCAP_MAGIC = b"\x89MCAP0\r\n"


class SourceError(MidspanError):
    """An input cannot be listed or read: the message names it."""


@dataclass(frozen=True)
class Source:
    """One input file: its URL (a local path, or ``protocol://...``), its size and what else
    tells a changed object from the same one (the etag, else the mtime)."""

    url: str
    size: int
    version: str  # etag or mtime, as the storage gives it
    box_hint: str = ""  # the archive folder's box id, if the path has the layout

    @property
    def is_local(self) -> bool:
        return "://" not in self.url or self.url.startswith("file://")

    def as_dict(self) -> dict:
        return asdict(self)


def storage_options(path: str | None) -> dict:
    """fsspec storage options from a JSON or TOML file (``--storage-options``); with none, {}:
    s3fs then finds credentials and the endpoint in the environment (AWS_ACCESS_KEY_ID,
    AWS_SECRET_ACCESS_KEY, AWS_ENDPOINT_URL) as every AWS client does."""
    if not path:
        return {}
    try:
        text = Path(path).read_bytes()
    except OSError as exc:
        raise SourceError(f"{path}: cannot read the storage options: {exc.strerror or exc}") from None
    from ..config import TomlError, parse_toml

    try:
        opts = parse_toml(text) if path.endswith(".toml") else json.loads(text)
    except TomlError as exc:
        raise SourceError(f"{path}: {exc}") from None
    except (ValueError, RecursionError) as exc:  # (JSON nested past the parser's depth: RecursionError)
        why = "nested deeper than the JSON parser can follow" if isinstance(exc, RecursionError) else exc
        raise SourceError(f"{path}: not JSON: {why}") from None
    if not isinstance(opts, dict):
        raise SourceError(f"{path}: the storage options must be a table of names and values")
    return opts


def box_hint(url: str) -> str:
    """The box id the archive's layout puts in the path (the folder above the day folder), or ''."""
    parts = url.rstrip("/").split("/")
    return parts[-3] if len(parts) >= 3 and _DAY.match(parts[-2]) else ""


def _version(info: dict) -> str:
    for k in ("ETag", "etag", "mtime", "LastModified", "last_modified", "created"):
        if info.get(k) is not None:
            v = info[k]
            return str(v.timestamp() if hasattr(v, "timestamp") else v).strip('"')
    return ""


def list_sources(inputs: list[str], options: dict | None = None) -> list[Source]:
    """Every ``*.mcap`` under the inputs (a file as given; a folder or prefix searched
    recursively), in URL order, without duplicates."""
    found: dict[str, Source] = {}
    for given in inputs:
        if "://" in given and not given.startswith("file://"):
            _list_remote(given, options or {}, found)
        else:
            _list_local(given[len("file://"):] if given.startswith("file://") else given, found)
    return [found[k] for k in sorted(found)]


def _list_local(given: str, found: dict[str, Source]) -> None:
    p = Path(given)
    if not p.exists():
        raise SourceError(f"{given}: no such file or folder")
    files = [p] if p.is_file() else sorted(f for f in p.rglob("*.mcap") if f.is_file())
    for f in files:
        st = f.stat()
        url = str(f.resolve())
        found[url] = Source(url, st.st_size, f"{st.st_mtime_ns}", box_hint(url))


def _client_errors() -> tuple[type[BaseException], ...]:
    """What an object store's client raises that is not an OSError: botocore's own errors (an
    endpoint that cannot be reached, no credentials) under s3fs."""
    try:
        from botocore.exceptions import BotoCoreError
    except ImportError:  # no S3 client installed: fsspec says so itself
        return ()
    return (BotoCoreError,)


def _list_remote(given: str, options: dict, found: dict[str, Source]) -> None:
    import fsspec

    protocol = given.split("://", 1)[0]
    try:
        fs = fsspec.filesystem(protocol, **options)
        if fs.isfile(given):
            infos = {given: fs.info(given)}
        else:
            infos = fs.find(given, detail=True)
    except (OSError, ValueError, *_client_errors()) as exc:
        raise SourceError(f"{given}: cannot list: {' '.join(str(exc).split())}") from None
    for name, info in infos.items():
        if info.get("type", "file") != "file" or not name.endswith(".mcap"):
            continue
        url = name if "://" in name else f"{protocol}://{name}"
        found[url] = Source(url, int(info.get("size") or 0), _version(info), box_hint(url))


def fetch(source: Source, folder: str, options: dict | None = None) -> str:
    """A local path holding the source's bytes: the file itself when local, else a copy in
    ``folder``. An object gone since the listing is a :class:`SourceError` saying so."""
    if source.is_local:
        path = source.url[len("file://"):] if source.url.startswith("file://") else source.url
        if not os.path.exists(path):
            raise SourceError(f"{source.url}: vanished since it was listed")
        return path
    import fsspec

    local = os.path.join(folder, os.path.basename(source.url) or "input.mcap")
    try:
        with fsspec.open(source.url, "rb", **(options or {})) as src, open(local, "wb") as dst:
            while chunk := src.read(8 << 20):
                dst.write(chunk)
    except FileNotFoundError:
        raise SourceError(f"{source.url}: vanished since it was listed") from None
    return local


def is_complete(path: str) -> bool:
    """The file ends with the MCAP magic: its writer closed it (else it was cut off mid-write)."""
    try:
        with open(path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            if fh.tell() < 2 * len(MCAP_MAGIC):
                return False
            fh.seek(-len(MCAP_MAGIC), os.SEEK_END)
            return fh.read() == MCAP_MAGIC
    except OSError:
        return False
