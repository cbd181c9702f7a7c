"""The archive's access key and secret, read from a file only its owner can read.

The secret never lives in the configuration (which is recorded into every MCAP
file, printed by ``config check`` and often kept in version control): the
configuration names the file (``archive.credentials_file``), and the file
must not be readable or writable by group or others (like ssh's private keys
and the AWS CLI's advice for ``~/.aws/credentials``); otherwise it is refused
with its path and mode, before any upload.

Two formats, told apart by the file name:

- TOML (``*.toml``): ``key = "..."`` and ``secret = "..."`` at the top or under ``[archive]``;
- INI (anything else, e.g. the AWS CLI's ``credentials``): a section (``[default]``
  or the first one) with ``aws_access_key_id``/``aws_secret_access_key`` or
  ``key``/``secret``.
"""
from __future__ import annotations

import configparser
import os
from dataclasses import dataclass, field

from ..config import TomlError, parse_toml
from ..private_file import check_owner_only
from . import ArchiveError


@dataclass(frozen=True)
class Credentials:
    key: str
    secret: str = field(repr=False)  # never in a log line or a traceback's repr

    def storage_options(self) -> dict:
        """The s3fs options that carry them."""
        return {"key": self.key, "secret": self.secret}


_KEY_NAMES = ("key", "aws_access_key_id", "access_key")
_SECRET_NAMES = ("secret", "aws_secret_access_key", "secret_key")


def check_private(path: str) -> os.stat_result:
    """Refuse a file that group or others may read or write, or that another user owns."""
    return check_owner_only(path, "archive.credentials_file", ArchiveError)


def load_credentials(path: str) -> Credentials:
    """The key and secret in ``path``; :class:`ArchiveError` says what is wrong with the file."""
    check_private(path)
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
        text = raw.decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ArchiveError(f"archive.credentials_file {path!r}: cannot read it: {exc}") from None
    if path.endswith(".toml"):
        try:
            data = parse_toml(raw)
        except TomlError as exc:
            raise ArchiveError(f"archive.credentials_file {path!r}: {exc}") from None
        table = data.get("archive", data) if isinstance(data.get("archive"), dict) else data
    else:
        parser = configparser.ConfigParser(interpolation=None)
        try:
            parser.read_string(text, source=path)
        except configparser.Error as exc:
            raise ArchiveError(f"archive.credentials_file {path!r}: not valid INI: {exc}") from None
        sections = parser.sections()
        if not sections:
            raise ArchiveError(f"archive.credentials_file {path!r}: no [section] with the key and secret")
        table = dict(parser["default" if parser.has_section("default") else sections[0]])
    key = next((table[k] for k in _KEY_NAMES if isinstance(table.get(k), str) and table[k]), "")
    secret = next((table[k] for k in _SECRET_NAMES if isinstance(table.get(k), str) and table[k]), "")
    if not key or not secret:
        missing = " and ".join(w for w, v in (("key", key), ("secret", secret)) if not v)
        raise ArchiveError(f"archive.credentials_file {path!r}: no {missing} in it (names: "
                           f"{'/'.join(_KEY_NAMES)} and {'/'.join(_SECRET_NAMES)})")
    return Credentials(key.strip(), secret.strip())
