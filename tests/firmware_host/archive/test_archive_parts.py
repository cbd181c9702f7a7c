"""The archive's small parts: credentials file, window, token bucket, target URLs, and the
uploader on a folder target (a mounted disk)."""
from __future__ import annotations

import hashlib
import json
import os

import pytest

from firmware_host.archive import ArchiveError
from firmware_host.archive.credentials import load_credentials
from firmware_host.archive.pacing import TokenBucket, Window
from firmware_host.archive.settings import ArchiveSettings
from firmware_host.archive.target import Target, recording_day
from firmware_host.archive.uploader import Uploader

NS = 10**9


def test_credentials_from_ini_and_toml(tmp_path):
    ini = tmp_path / "credentials"
    ini.write_text("[default]\naws_access_key_id = AK1\naws_secret_access_key = S1\n")
    ini.chmod(0o600)
    c = load_credentials(str(ini))
    assert (c.key, c.secret) == ("AK1", "S1") and "S1" not in repr(c)
    toml = tmp_path / "archive.toml"
    toml.write_text('[archive]\nkey = "AK2"\nsecret = "S2"\n')
    toml.chmod(0o400)
    assert load_credentials(str(toml)).storage_options() == {"key": "AK2", "secret": "S2"}


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o660, 0o622])
def test_credentials_readable_by_others_are_refused_with_path_and_mode(tmp_path, mode):
    f = tmp_path / "credentials"
    f.write_text("[default]\nkey = a\nsecret = b\n")
    f.chmod(mode)
    with pytest.raises(ArchiveError, match=rf"{f}.*mode 0{mode:o}.*only by its owner"):
        load_credentials(str(f))


def test_credentials_without_a_secret_or_missing_say_so(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('key = "a"\n')
    f.chmod(0o600)
    with pytest.raises(ArchiveError, match="no secret"):
        load_credentials(str(f))
    with pytest.raises(ArchiveError, match="cannot read"):
        load_credentials(str(tmp_path / "absent"))
    f.write_text("key = " + "[" * 100_000 + "]" * 100_000 + "\n")  # nested past what tomllib recurses
    with pytest.raises(ArchiveError, match="not valid TOML"):
        load_credentials(str(f))


def test_window_wraps_midnight_and_follows_the_time_zone():
    w = Window.parse("22:00-06:00", "UTC")
    day = 1_765_756_800 * NS  # 2025-12-15 00:00 UTC
    assert w.is_open(day + 23 * 3600 * NS) and w.is_open(day + 5 * 3600 * NS)
    assert not w.is_open(day + 6 * 3600 * NS) and not w.is_open(day + 12 * 3600 * NS)
    assert w.seconds_until_open(day + 12 * 3600 * NS) == 10 * 3600
    berlin = Window.parse("22:00-06:00", "Europe/Berlin")  # UTC+1 in December
    assert berlin.is_open(day + 21 * 3600 * NS) and not berlin.is_open(day + 5 * 3600 * NS + 30 * 60 * NS)
    assert Window.parse("always").is_open(day) and Window.parse("").always
    for bad in ("22-06", "25:00-06:00", "10:00-10:00", "22:00-06:61"):
        with pytest.raises(ArchiveError, match="archive.window"):
            Window.parse(bad)
    with pytest.raises(ArchiveError, match="archive.timezone"):
        Window.parse("always", "Mars/Olympus")


def test_token_bucket_holds_the_average_rate():
    t = [0]
    slept = []

    def sleep(s):
        slept.append(s)
        t[0] += int(s * NS)
    b = TokenBucket(1000.0, burst_s=1.0, clock_ns=lambda: t[0], sleep=sleep)
    for _ in range(50):
        b.take(200)
    # 10 000 bytes at 1000 B/s with one second of credit to start: 9 s of waiting
    assert abs(t[0] / NS - 9.0) < 1e-6 and b.sent_bytes == 10_000
    free = TokenBucket(0, clock_ns=lambda: 0, sleep=sleep)
    n = len(slept)
    free.take(10**9)
    assert len(slept) == n


def test_target_urls_and_layout(tmp_path):
    t = Target.parse("s3://midspan-archive/fleet/a")
    assert (t.kind, t.bucket, t.root) == ("s3", "midspan-archive", "midspan-archive/fleet/a")
    rec = tmp_path / "midspan-20261217T230000Z-0003.mcap"
    assert recording_day(rec) == "2026-12-17"
    assert t.object_path("box-1", rec) == "midspan-archive/fleet/a/box-1/2026-12-17/" + rec.name
    assert t.manifest_path("box-1", "2026-12-17").endswith("box-1/2026-12-17/manifest.json")
    assert Target.parse(f"file://{tmp_path}/arch").root == f"{tmp_path}/arch"
    for bad, why in (("s3://Bad_Bucket/x", "bucket name"), ("ftp://x/y", "scheme"),
                     ("relative/path", "absolute"), ("s3://k:s@bucket/p", "credentials"), ("", "empty"),
                     ("s3://[::1", "is not a URL")):  # (urllib: ValueError 'Invalid IPv6 URL')
        with pytest.raises(ArchiveError, match=why):
            Target.parse(bad)


def test_folder_target_ships_verifies_resumes_and_writes_sidecar_and_manifest(tmp_path):
    rec = tmp_path / "rec"
    rec.mkdir()
    a = rec / "midspan-20261216T010000Z-0001.mcap"
    a.write_bytes(os.urandom(10_000))
    settings = ArchiveSettings(url=f"file://{tmp_path}/arch", box_id="b1", part_size_bytes=4096, retry_s=0.0)
    up = Uploader(settings, rec)
    real = up.store.put_part
    calls = []

    def put(*args, **kw):
        calls.append(args[2])
        if len(calls) == 2:
            up.stop()  # stopped after the second part
        return real(*args, **kw)
    up.store.put_part = put
    assert up.run_once() is False
    again = Uploader(settings, rec)
    real2 = again.store.put_part
    again.store.put_part = lambda *a_, **kw: (calls.append(a_[2]), real2(*a_, **kw))[1]
    assert again.run_once() is True
    assert calls == [1, 2, 3]  # part 3 only after the restart
    obj = tmp_path / "arch" / "b1" / "2026-12-16" / a.name
    assert obj.read_bytes() == a.read_bytes() and not obj.with_name(a.name + ".partial").exists()
    sha = hashlib.sha256(a.read_bytes()).hexdigest()
    assert obj.with_name(a.name + ".sha256").read_text().split() == [sha, a.name]
    man = json.loads((obj.parent / "manifest.json").read_text())
    assert man["box_id"] == "b1" and man["files"][0]["sha256"] == sha and man["files"][0]["size"] == 10_000
    assert again.is_verified(a)


@pytest.mark.parametrize("content", ['{"something": "else"}', "[" * 100_000 + "]" * 100_000])
def test_a_state_file_that_is_not_ours_is_kept_aside_and_everything_is_shipped_again(tmp_path, caplog, content):
    from firmware_host.archive.state import STATE_NAME, ArchiveState

    (tmp_path / STATE_NAME).write_text(content)  # (the second: nested past what the JSON parser recurses)
    st = ArchiveState(tmp_path)
    assert st.files == {} and (tmp_path / (STATE_NAME + ".broken")).read_text() == content
    assert "uploaded again" in caplog.text
    st.update("midspan-a.mcap", status="verified")
    assert ArchiveState(tmp_path).is_verified(tmp_path / "midspan-a.mcap")
