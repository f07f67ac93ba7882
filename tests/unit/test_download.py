"""libeamsnet.download.fetch against a local fault-injecting HTTP server (no internet needed)."""

from __future__ import annotations

import hashlib
import socket
import urllib.error

import numpy as np
import pytest

from helpers.httpserver import etag, free_port, serve
from libeamsnet.data import download
from libeamsnet.data.download import fetch
from libeamsnet.errors import DownloadError

pytestmark = pytest.mark.usefixtures("no_proxy")
SIZE = 200_000


@pytest.fixture
def blob(tmp_path):
    """(server root, file bytes): one random 200 kB file, blob.bin."""
    root = tmp_path / "www"
    root.mkdir()
    data = np.random.default_rng(0).integers(0, 256, SIZE, dtype=np.uint8).tobytes()
    (root / "blob.bin").write_bytes(data)
    return root, data


def _get(server, dest, **kw):
    kw = {"progress": False, "backoff": 0.0, **kw}
    return fetch(f"{server.url}/blob.bin", dest, **kw)


def _leftovers(dest):
    """Files of this download beside the URL record (<dest>.source, tested on its own)."""
    return sorted(p.name for p in dest.parent.glob(dest.name + "*") if p.suffix != ".source")


def test_downloads_exact_bytes_verified_and_leaves_no_part(blob, tmp_path):
    root, data = blob
    dest = tmp_path / "out" / "blob.bin"
    with serve(root) as srv:
        got = _get(srv, dest, expected_size=SIZE, sha256=hashlib.sha256(data).hexdigest())
    assert got == dest and dest.read_bytes() == data
    assert _leftovers(dest) == ["blob.bin"] and (dest.parent / "blob.bin.source").is_file()
    assert [r.range for r in srv.requests] == [None]


def test_skips_when_dest_is_already_valid_and_replaces_a_corrupt_copy(blob, tmp_path):
    root, data = blob
    dest = tmp_path / "blob.bin"
    sha = hashlib.sha256(data).hexdigest()
    with serve(root) as srv:
        _get(srv, dest, sha256=sha)
        _get(srv, dest, sha256=sha)
        assert len(srv.requests) == 1  # second call: cached
        dest.write_bytes(b"x" * SIZE)  # corrupt the cached copy: same size, wrong hash
        _get(srv, dest, sha256=sha)
        assert len(srv.requests) == 2 and dest.read_bytes() == data


def interrupted(tmp_path, first_bytes: bytes, validator: str | None):
    """What an interrupted download leaves: the .part and the server's validator of it."""
    (tmp_path / "blob.bin.part").write_bytes(first_bytes)
    if validator is not None:
        (tmp_path / "blob.bin.part.validator").write_text(validator)


def test_resumes_a_partial_with_a_range_request(blob, tmp_path):
    root, data = blob
    dest = tmp_path / "blob.bin"
    interrupted(tmp_path, data[:50_000], etag(root / "blob.bin"))
    with serve(root) as srv:
        _get(srv, dest, expected_size=SIZE)
    (req,) = srv.requests
    assert req.range == "bytes=50000-" and req.status == 206 and req.sent == SIZE - 50_000
    assert dest.read_bytes() == data and _leftovers(dest) == ["blob.bin"]


def test_a_partial_of_a_file_changed_since_is_not_spliced(blob, tmp_path):
    root, data = blob
    dest = tmp_path / "blob.bin"
    old = bytes(reversed(data))  # the remote file was another version when the download broke off
    interrupted(tmp_path, old[:50_000], etag(root / "blob.bin") + "-old")
    with serve(root) as srv:
        _get(srv, dest, expected_size=SIZE)
    (req,) = srv.requests
    assert req.range == "bytes=50000-" and req.status == 200  # If-Range did not match: the whole file
    assert dest.read_bytes() == data and _leftovers(dest) == ["blob.bin"]


def test_a_partial_without_validator_or_hash_starts_over(blob, tmp_path):
    root, data = blob
    dest = tmp_path / "blob.bin"
    interrupted(tmp_path, b"\0" * 50_000, None)  # e.g. left by an older libeamsnet
    with serve(root) as srv:
        _get(srv, dest)
    assert [(r.range, r.status) for r in srv.requests] == [(None, 200)]
    assert dest.read_bytes() == data


def test_an_html_page_is_never_cached_and_the_next_run_asks_again(blob, tmp_path):
    root, data = blob
    dest = tmp_path / "blob.bin"
    with serve(root, html_first=1) as srv:
        with pytest.raises(DownloadError, match="HTML page"):
            _get(srv, dest, retries=0)
        assert _leftovers(dest) == []
        _get(srv, dest)  # a clean rerun against a good server: it is asked again
    assert [r.status for r in srv.requests] == [200, 200] and dest.read_bytes() == data


def test_restarts_from_zero_when_the_server_ignores_range(blob, tmp_path):
    root, data = blob
    dest = tmp_path / "blob.bin"
    interrupted(tmp_path, b"\0" * 50_000, etag(root / "blob.bin"))  # appending to this would corrupt the file
    with serve(root, ignore_range=True) as srv:
        _get(srv, dest)
    (req,) = srv.requests
    assert req.range == "bytes=50000-" and req.status == 200
    assert dest.read_bytes() == data


def test_cut_connection_is_retried_and_resumed(blob, tmp_path):
    root, data = blob
    dest = tmp_path / "blob.bin"
    with serve(root, cut_first=2, cut_after=30_000) as srv:
        _get(srv, dest, retries=2, sha256=hashlib.sha256(data).hexdigest())
    assert [(r.range, r.sent) for r in srv.requests] == [
        (None, 30_000),
        ("bytes=30000-", 30_000),
        ("bytes=60000-", SIZE - 60_000),
    ]
    assert dest.read_bytes() == data


def test_complete_partial_answered_416_is_finished_without_refetching(blob, tmp_path):
    root, data = blob
    dest = tmp_path / "blob.bin"
    interrupted(tmp_path, data, etag(root / "blob.bin"))
    with serve(root) as srv:
        _get(srv, dest)
    assert [r.status for r in srv.requests] == [416]
    assert dest.read_bytes() == data and _leftovers(dest) == ["blob.bin"]


@pytest.mark.parametrize("status", [503, 500, 429])
def test_transient_errors_are_retried(blob, tmp_path, status):
    root, data = blob
    dest = tmp_path / "blob.bin"
    with serve(root, fail_first=3, fail_status=status) as srv:
        _get(srv, dest, retries=3)
    assert [r.status for r in srv.requests] == [status] * 3 + [200]
    assert dest.read_bytes() == data


def test_gives_up_after_the_retries_and_writes_no_dest(blob, tmp_path):
    root, _ = blob
    dest = tmp_path / "blob.bin"
    with serve(root, fail_first=4) as srv, pytest.raises(DownloadError) as e:
        _get(srv, dest, retries=3)
    assert len(srv.requests) == 4  # 1 + 3 retries, then stop
    msg = str(e.value)
    assert "blob.bin" in msg and "503" in msg and "4 attempts" in msg
    assert not dest.exists()


def test_timeout_is_retried(blob, tmp_path):
    root, data = blob
    dest = tmp_path / "blob.bin"
    with serve(root, delay_first=1, delay_s=1.0) as srv:
        _get(srv, dest, timeout=0.3, retries=1)
    assert len(srv.requests) == 2 and dest.read_bytes() == data


def test_sha256_mismatch_deletes_the_download(blob, tmp_path):
    root, data = blob
    dest = tmp_path / "blob.bin"
    with serve(root) as srv, pytest.raises(DownloadError) as e:
        _get(srv, dest, sha256="0" * 64)
    msg = str(e.value)
    assert f"{srv.url}/blob.bin" in msg and str(dest) in msg
    assert "sha256 mismatch" in msg and "0" * 64 in msg and hashlib.sha256(data).hexdigest() in msg
    assert _leftovers(dest) == []


def test_size_mismatch_is_an_error(blob, tmp_path):
    root, _ = blob
    dest = tmp_path / "blob.bin"
    with serve(root) as srv, pytest.raises(DownloadError) as e:
        _get(srv, dest, expected_size=SIZE + 1)
    assert f"expected {SIZE + 1} bytes" in str(e.value) and str(SIZE) in str(e.value)
    assert _leftovers(dest) == []


def test_verify_callback_rejects_content(blob, tmp_path):
    root, _ = blob
    dest = tmp_path / "blob.bin"

    def verify(path):
        raise ValueError("header says (3, 7, 2)")

    with serve(root) as srv, pytest.raises(DownloadError, match=r"content check failed: header says"):
        _get(srv, dest, verify=verify)
    assert _leftovers(dest) == []


def test_404_fails_at_once_without_retrying(blob, tmp_path):
    root, _ = blob
    dest = tmp_path / "missing.bin"
    with serve(root) as srv, pytest.raises(DownloadError) as e:
        fetch(f"{srv.url}/missing.bin", dest, retries=3, progress=False, backoff=0.0)
    assert len(srv.requests) == 1
    assert "404" in str(e.value) and f"{srv.url}/missing.bin" in str(e.value)
    assert _leftovers(dest) == []


def _assert_offline(msg, key):
    assert "offline" in msg and "download.source=simulated" in msg and key in msg and "http.server" in msg


def test_connection_refused_says_offline_and_how_to_proceed(tmp_path, monkeypatch):
    sleeps = []
    monkeypatch.setattr(download.time, "sleep", sleeps.append)
    dest = tmp_path / "x.bin"
    url = f"http://127.0.0.1:{free_port()}/x.bin"
    with pytest.raises(DownloadError) as e:
        fetch(url, dest, retries=3, backoff=10.0, progress=False, base_url_key="download.akit.base_url")
    _assert_offline(str(e.value), "download.akit.base_url")
    assert sleeps == [] and "giving up" not in str(e.value)  # no pointless retries: it fails at once
    assert url in str(e.value) and _leftovers(dest) == []


def test_connection_refused_after_a_server_answer_is_retried(blob, tmp_path, monkeypatch):
    """A refusal once the server has answered (e.g. it restarts) is transient, not "offline"."""
    root, data = blob
    with serve(root, fail_first=1) as srv:
        real_open, calls = download._open, []

        def flaky(url, headers, timeout):
            calls.append(url)
            if len(calls) == 2:
                raise urllib.error.URLError(ConnectionRefusedError(111, "Connection refused"))
            return real_open(url, headers, timeout)

        monkeypatch.setattr(download, "_open", flaky)
        _get(srv, tmp_path / "blob.bin", retries=2)
    assert len(calls) == 3 and (tmp_path / "blob.bin").read_bytes() == data


def test_dns_failure_says_offline_without_retrying(tmp_path, monkeypatch):
    calls = []

    def no_dns(url, headers, timeout):
        calls.append(url)
        raise urllib.error.URLError(socket.gaierror(socket.EAI_NONAME, "Name or service not known"))

    monkeypatch.setattr(download, "_open", no_dns)
    with pytest.raises(DownloadError) as e:
        fetch("https://raw.githubusercontent.com/x/y", tmp_path / "y", retries=3, backoff=0.0, progress=False)
    assert len(calls) == 1
    _assert_offline(str(e.value), "download.<source>.base_url")


def test_progress_bar_only_when_asked(blob, tmp_path, capsys):
    root, _ = blob
    with serve(root) as srv:
        fetch(f"{srv.url}/blob.bin", tmp_path / "a.bin", progress=False)
        assert capsys.readouterr().err == ""
        fetch(f"{srv.url}/blob.bin", tmp_path / "b.bin", progress=True)
        assert "b.bin" in capsys.readouterr().err


def test_file_urls_work_for_local_mirrors(blob, tmp_path):
    root, data = blob
    dest = tmp_path / "copy.bin"
    fetch((root / "blob.bin").as_uri(), dest, progress=False, expected_size=SIZE)
    assert dest.read_bytes() == data
    with pytest.raises(DownloadError, match="cannot read the local file"):
        fetch((root / "nope.bin").as_uri(), tmp_path / "nope.bin", progress=False, backoff=0.0)


def test_bad_url_scheme_is_a_clear_error(tmp_path):
    with pytest.raises(DownloadError, match="not a valid URL"):
        fetch("htp:/oops/x.bin", tmp_path / "x.bin", progress=False)


def test_a_file_cached_from_another_url_is_fetched_again(tmp_path):
    """A changed base_url must not silently reuse the files of the old one (no size or hash to tell)."""
    for name, text in (("a", "old"), ("b", "new")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "f.csv").write_text(text)
    dest = tmp_path / "cache" / "f.csv"
    fetch((tmp_path / "a/f.csv").as_uri(), dest, progress=False)
    fetch((tmp_path / "a/f.csv").as_uri(), dest, progress=False)  # same URL: the cache
    (tmp_path / "a/f.csv").write_text("changed at the source")
    assert fetch((tmp_path / "a/f.csv").as_uri(), dest, progress=False).read_text() == "old"
    assert fetch((tmp_path / "b/f.csv").as_uri(), dest, progress=False).read_text() == "new"
    assert "new" not in (tmp_path / "cache/f.csv.source").read_text()  # a hash, not the URL


def test_errors_never_show_the_password_of_the_url(tmp_path, monkeypatch):
    monkeypatch.setattr(download.time, "sleep", lambda s: None)
    url = f"http://bob:PLANTED-pw@127.0.0.1:{free_port()}/x.bin?token=PLANTED-tok"
    with pytest.raises(DownloadError) as e:
        fetch(url, tmp_path / "x.bin", retries=1, progress=False)
    assert "PLANTED" not in str(e.value) and "bob:***@127.0.0.1" in str(e.value) and "token=***" in str(e.value)


def test_a_user_and_password_in_the_url_go_in_a_basic_auth_header(blob, tmp_path, monkeypatch):
    """``http://user:pw@host/...``: urllib would resolve ``user:pw@host`` as a host name; the request goes to
    the host with ``Authorization: Basic``, and no message shows the password. A "[" in a URL is a
    DownloadError, not a ValueError traceback."""
    import base64

    real_open, seen = download._open, []

    def spy(url, headers, timeout):
        seen.append((url, headers.get("Authorization")))
        return real_open(url, headers, timeout)

    monkeypatch.setattr(download, "_open", spy)
    root, data = blob
    with serve(root) as srv:
        fetch(
            f"{srv.url}/blob.bin".replace("http://", "http://me:p%40ss@"), tmp_path / "f.bin", retries=0, progress=False
        )
    assert (tmp_path / "f.bin").read_bytes() == data
    assert seen[0] == (f"{srv.url}/blob.bin", "Basic " + base64.b64encode(b"me:p@ss").decode())
    with pytest.raises(DownloadError, match=r"not a valid URL \(Invalid IPv6 URL\)") as e:
        fetch("http://me:s3cret@[::1/x", tmp_path / "g.bin", retries=0, progress=False)
    assert "s3cret" not in str(e.value)
