"""The record beside each cached download, ``<file>.source``: size, sha256, a hash of the URL, the URL
without its user info and query, the time. A cached file is reused only while it matches its record."""

from __future__ import annotations

import hashlib
import json
import time
import urllib.parse
from pathlib import Path

from ..io import sha256_file, write_text


def record_path(dest: Path) -> Path:
    return dest.with_name(dest.name + ".source")


def url_digest(url: str) -> str:
    return hashlib.sha256(url.encode()).hexdigest()  # hashed: a password in the URL never lands on disk


def _shown_url(url: str) -> str:
    """The URL without user info, query or fragment (where passwords and tokens go)."""
    parts = urllib.parse.urlsplit(url)
    return urllib.parse.urlunsplit(parts._replace(netloc=parts.netloc.rsplit("@", 1)[-1], query="", fragment=""))


def write_record(dest: Path, url: str) -> None:
    """``<dest>.source``: what the cached file is (size, sha256, where from, when), written with it."""
    record = {
        "url_sha256": url_digest(url),
        "url": _shown_url(url),
        "size": dest.stat().st_size,
        "sha256": sha256_file(dest),
        "fetched_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    write_text(record_path(dest), json.dumps(record, indent=2) + "\n")


def cache_problem(dest: Path, url: str) -> str | None:
    """Why the cached ``dest`` may not be reused: no record (a cache of an older version, or a file put
    there by hand), another URL, or other bytes than the record's (truncated, edited, flipped)."""
    try:
        record = json.loads(record_path(dest).read_text())
    except (OSError, ValueError):
        return "it has no valid cache record"
    if not isinstance(record, dict) or record.get("url_sha256") != url_digest(url):
        return "it was cached from another URL"
    size = dest.stat().st_size
    if size != record.get("size"):
        return f"it has {size} bytes, its record {record.get('size')} (truncated or changed)"
    if sha256_file(dest) != record.get("sha256"):
        return "its sha256 differs from its record's (the file changed since it was fetched)"
    return None
