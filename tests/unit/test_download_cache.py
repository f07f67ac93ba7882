"""The download cache is verified: a cached file is reused only while it matches the record written with
it; a truncated, edited, unrecorded or unparsable one is fetched once more (fault injection)."""

from __future__ import annotations

import json
import shutil

import pytest

from helpers.httpserver import serve
from helpers.paths import SHARED_DATA
from libeamsnet.data import download
from libeamsnet.data.download import fetch
from libeamsnet.data.sources import DownloadConfig, load_source
from libeamsnet.errors import DownloadError

pytestmark = pytest.mark.usefixtures("no_proxy")


@pytest.fixture
def mirror(tmp_path):
    """A mirror of three real A-KIT runs (the public layout), to be broken and mended by a test."""
    src = SHARED_DATA / "akit" / "Data"
    if not (src / "Trajectory3" / "DVL_trajectory3.csv").is_file():
        pytest.skip(f"shared A-KIT data not found at {src} (the repository's sibling shared/ folder)")
    www = tmp_path / "www"
    for n in (1, 2, 3):
        shutil.copytree(src / f"Trajectory{n}", www / "Data" / f"Trajectory{n}")
    return www


def _akit_cfg(tmp_path, url) -> DownloadConfig:
    cfg = DownloadConfig(source="akit", cache_dir=str(tmp_path / "cache"), progress=False, retries=0)
    cfg.akit.train, cfg.akit.val, cfg.akit.test = [1], [2], [3]
    cfg.akit.base_url = url
    return cfg


DVL1 = "akit/Data/Trajectory1/DVL_trajectory1.csv"


def test_a_truncated_cached_file_is_fetched_again(tmp_path, mirror, capsys):
    """F06: `truncate -s 15000` of a cached DVL file was reused (188 samples instead of 398, the last row
    parsed from the cut text)."""
    with serve(mirror) as srv:
        first = load_source(_akit_cfg(tmp_path, srv.url))
        cached = tmp_path / "cache" / DVL1
        with open(cached, "r+b") as f:
            f.truncate(15000)
        n = len(srv.requests)
        again = load_source(_akit_cfg(tmp_path, srv.url))
    assert len(again["train"].dvl_v) == len(first["train"].dvl_v)
    assert [r.path for r in srv.requests[n:]] == ["Data/Trajectory1/DVL_trajectory1.csv"]  # that file alone
    assert cached.read_bytes() == (mirror / "Data/Trajectory1/DVL_trajectory1.csv").read_bytes()
    assert "fetched again" in capsys.readouterr().err


def test_a_flipped_byte_in_the_cache_is_fetched_again(tmp_path):
    """A byte changed in place keeps the size and still parses: only the recorded sha256 tells."""
    (tmp_path / "src.csv").write_text("a,b\n1,2\n")
    dest = tmp_path / "cache" / "f.csv"
    fetch((tmp_path / "src.csv").as_uri(), dest, progress=False)
    dest.write_text("a,b\n1,3\n")
    assert fetch((tmp_path / "src.csv").as_uri(), dest, progress=False).read_text() == "a,b\n1,2\n"


def test_the_record_holds_size_sha256_url_without_secrets_and_time(tmp_path, monkeypatch):
    body = b"x" * 100
    monkeypatch.setattr(download, "_open", lambda url, headers, timeout: _Resp(body))
    dest = tmp_path / "f.bin"
    fetch("https://user:s3cret@example.org/f.bin?token=abc", dest, progress=False)
    record = json.loads((tmp_path / "f.bin.source").read_text())
    assert record["size"] == 100 and len(record["sha256"]) == 64 and record["fetched_at"].endswith("Z")
    assert record["url"] == "https://example.org/f.bin"
    assert "s3cret" not in (tmp_path / "f.bin.source").read_text() and "abc" not in record["url"]


def test_a_cached_file_without_a_record_is_fetched_again(tmp_path):
    (tmp_path / "src.csv").write_text("new")
    dest = tmp_path / "cache" / "f.csv"
    dest.parent.mkdir()
    dest.write_text("put there by hand")
    assert fetch((tmp_path / "src.csv").as_uri(), dest, progress=False).read_text() == "new"


def test_an_html_page_served_as_csv_is_not_cached_and_a_mended_mirror_works(tmp_path, mirror):
    """D19b: a mirror answered each CSV with a sign-in page without text/html; the page was cached and
    every rerun failed on it after the mirror was fixed."""
    with serve(mirror, html_first=1, html_type="text/plain") as srv, pytest.raises(DownloadError) as e:
        load_source(_akit_cfg(tmp_path, srv.url))
    assert "content check failed" in str(e.value) and "IMU_trajectory1.csv" in str(e.value)
    assert not list((tmp_path / "cache").rglob("IMU_trajectory1.csv"))  # nothing cached
    with serve(mirror) as srv:
        splits = load_source(_akit_cfg(tmp_path, srv.url))
    assert len(splits["train"].dvl_v) > 300


def test_a_cached_file_that_no_longer_parses_is_fetched_again(tmp_path, mirror):
    with serve(mirror) as srv:
        load_source(_akit_cfg(tmp_path, srv.url))
        cached = tmp_path / "cache" / DVL1
        cached.write_text("<html>not a CSV</html>\n")  # and its record: as if cached so by an older version
        (tmp_path / "cache" / (DVL1 + ".source")).unlink()
        again = load_source(_akit_cfg(tmp_path, srv.url))
    assert len(again["train"].dvl_v) > 300


class _Resp:
    def __init__(self, body: bytes):
        self.body, self.status = body, 200
        self.headers = {"Content-Length": str(len(body))}

    def read(self, n):
        out, self.body = self.body[:n], self.body[n:]
        return out

    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False
