"""Fetch one remote file robustly: resume, bounded retries, verification, atomic rename.

Only the stdlib (urllib) is used, so the ``download`` stage adds no dependency. The file is streamed
to ``<dest>.part``; ``dest`` itself appears only once the whole file is there and verified, so an
interrupted or corrupt download never looks like a cached one. A ``.part`` left by a lost connection
is resumed with an HTTP Range request on the next attempt (or the next run), conditioned on the file
not having changed meanwhile (If-Range with the validator kept in ``<dest>.part.validator``).
An HTML page answered with 200 (a login or error page) is refused before anything is cached.
``<dest>.source`` records each cached file (its size and sha256, a hash of the URL and the URL without
its user info and query, the time): a cached file is reused only when it still matches its record and
came from the same URL; a truncated, edited or unrecorded one is fetched again. Error messages never show a password or token of the URL; a
``user:password@`` in it is sent as HTTP Basic authentication.
"""

from __future__ import annotations

import errno
import functools
import http.client
import os
import socket
import ssl
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable
from pathlib import Path

from tqdm import tqdm

from ..errors import DownloadError
from ..io import make_dir, sha256_file
from ..uris import mask
from .cache_record import cache_problem, record_path, url_digest, write_record

USER_AGENT = "libeamsnet/0.1 (python-urllib)"
CHUNK = 1 << 16
MAX_BACKOFF_S = 30.0
# Statuses worth another try; every other 4xx is the caller's mistake and is reported at once.
RETRY_STATUS = {408, 425, 429}
# Errno values that mean "no route to anything": there is no point in retrying those.
UNREACHABLE_ERRNOS = {errno.ECONNREFUSED, errno.ENETUNREACH, errno.EHOSTUNREACH, errno.ENETDOWN}


class _Transient(Exception):
    """One attempt failed in a way another attempt may fix."""

    def __init__(self, message: str, reached: bool):
        super().__init__(message)
        self.reached = reached  # did the server answer at all (vs. a connection-level failure)?


class _Unreachable(Exception):
    """The host could not be contacted at all (DNS failure, connection refused, no network)."""


def offline_message(url: str, reason: object, base_url_key: str) -> str:
    host = urllib.parse.urlsplit(url).netloc or url
    return (
        f"cannot reach {host} to download {url} ({reason}): this machine seems to be offline "
        f"(or the host is down). To proceed, use the embedded data with download.source=simulated "
        f"(the default; e.g. dvc exp run -S download.source=simulated), or point {base_url_key} at a "
        f"mirror or at a local `python -m http.server` serving a copy of the files "
        f"(e.g. -S {base_url_key}=http://127.0.0.1:8000)."
    )


def basic_auth(url: str, headers: dict[str, str]) -> tuple[str, dict[str, str]]:
    """``http://user:pw@host/...`` -> the URL without its user info and an ``Authorization: Basic`` header
    (urllib would take ``user:pw@host`` for the host name)."""
    import base64

    parts = urllib.parse.urlsplit(url)
    if "@" not in parts.netloc:
        return url, headers
    userinfo, host = parts.netloc.rsplit("@", 1)
    user, _, password = userinfo.partition(":")
    token = base64.b64encode(f"{urllib.parse.unquote(user)}:{urllib.parse.unquote(password)}".encode()).decode()
    return urllib.parse.urlunsplit(parts._replace(netloc=host)), {**headers, "Authorization": f"Basic {token}"}


def _open(url: str, headers: dict[str, str], timeout: float):
    """The one network call (a seam for tests)."""
    return urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=timeout)


def _is_unreachable(reason: object) -> bool:
    if isinstance(reason, socket.gaierror):
        return True
    return isinstance(reason, OSError) and not isinstance(reason, TimeoutError) and reason.errno in UNREACHABLE_ERRNOS


def _content_range(value: str | None) -> tuple[int | None, int | None]:
    """'bytes 100-199/200' -> (100, 200); 'bytes */200' -> (None, 200); unparsable -> (None, None)."""
    try:
        unit, spec = (value or "").split(" ", 1)
        rng, total = spec.strip().split("/")
        start = None if rng == "*" else int(rng.split("-")[0])
        return start, (None if total == "*" else int(total))
    except ValueError:
        return None, None


def _validator_path(part: Path) -> Path:
    return part.with_name(part.name + ".validator")


def _resume_headers(part: Path, expected_size: int | None, sha256: str | None) -> dict[str, str]:
    """Range (+ If-Range) to continue ``part``, or {} after deleting it. A partial is continued only
    when the server's validator (ETag / Last-Modified) of its first bytes was kept - the server then
    sends the whole file anew if it has changed since (If-Range) - or when the final sha256 check will
    catch a mix of two versions; otherwise appending could splice two versions into one cached file."""
    have = part.stat().st_size if part.is_file() else 0
    validator = _validator_path(part).read_text().strip() if _validator_path(part).is_file() else ""
    if have and (expected_size is None or have <= expected_size) and (validator or sha256):
        return {"Range": f"bytes={have}-", **({"If-Range": validator} if validator else {})}
    part.unlink(missing_ok=True)
    _validator_path(part).unlink(missing_ok=True)
    return {}


def _check_not_a_page(url: str, resp) -> None:
    """A 200 with an HTML page (a login, error or proxy page) is not the file: never cache it."""
    ctype = (resp.headers.get("Content-Type") or "").lower()
    if "text/html" in ctype and not urllib.parse.urlsplit(url).path.lower().endswith((".html", ".htm")):
        raise DownloadError(
            f"{url}: the server sent an HTML page (Content-Type {ctype!r}), not the file: a "
            "login, error or proxy page? Nothing was cached; check the base_url"
        )


def _attempt(
    url: str, part: Path, expected_size: int | None, timeout: float, progress: bool, sha256: str | None = None
) -> None:
    """One request: append to (or restart) ``part``. Returns when the server sent the whole body."""
    headers = {"User-Agent": USER_AGENT, "Accept-Encoding": "identity", **_resume_headers(part, expected_size, sha256)}
    have = part.stat().st_size if "Range" in headers else 0
    resp = _request(url, headers, part, have, expected_size, timeout)
    if resp is not None:
        _receive(resp, url, part, have, expected_size, progress)


def _request(url: str, headers: dict, part: Path, have: int, expected_size: int | None, timeout: float):
    """The response to one request; None when a resume finds ``part`` already complete (HTTP 416)."""
    try:
        return _open(*basic_auth(url, headers), timeout)
    except urllib.error.HTTPError as e:
        e.close()
        if e.code == 416 and have:  # nothing left after `have`: the partial may already be complete
            _, total = _content_range(e.headers.get("Content-Range"))
            if have == (total if total is not None else expected_size):
                return None
            part.unlink()
            raise _Transient(f"HTTP 416 when resuming at byte {have}; restarting from zero", reached=True) from e
        if e.code in RETRY_STATUS or e.code >= 500:
            raise _Transient(f"HTTP {e.code} {e.reason}", reached=True) from e
        hint = " (no such file: check the base_url and the file name)" if e.code in (404, 410) else ""
        raise DownloadError(f"{url}: HTTP {e.code} {e.reason}{hint}") from None
    except urllib.error.URLError as e:
        if urllib.parse.urlsplit(url).scheme == "file":
            raise DownloadError(f"{url}: cannot read the local file ({e.reason})") from None
        if isinstance(e.reason, ssl.SSLCertVerificationError):
            raise DownloadError(f"{url}: TLS certificate verification failed ({e.reason})") from None
        if _is_unreachable(e.reason):
            raise _Unreachable(e.reason) from None
        raise _Transient(f"connection failed: {e.reason}", reached=False) from None
    except (TimeoutError, ConnectionError, http.client.HTTPException, OSError) as e:
        if _is_unreachable(e):
            raise _Unreachable(e) from None
        raise _Transient(f"connection failed: {type(e).__name__}: {e}", reached=False) from None


def _receive(resp, url: str, part: Path, have: int, expected_size: int | None, progress: bool) -> None:
    """The response's body appended to ``part`` (206 at ``have``) or written afresh (200)."""
    with resp:
        status = resp.status or 200  # file:// responses have no status
        _check_not_a_page(url, resp)
        if have and status == 206:
            start, total = _content_range(resp.headers.get("Content-Range"))
            if start != have:
                part.unlink()
                raise _Transient(f"server resumed at byte {start}, not {have}; restarting from zero", reached=True)
            mode = "ab"
        else:  # 200: no Range sent, the server ignored it, or the file changed (If-Range): start over
            mode, have = "wb", 0
        length = resp.headers.get("Content-Length")
        length = int(length) if length and length.isdigit() else None
        total = have + length if length is not None else expected_size
        if expected_size is not None and total != expected_size:
            part.unlink(missing_ok=True)
            _validator_path(part).unlink(missing_ok=True)
            raise DownloadError(f"{url}: size mismatch: expected {expected_size} bytes, the server sends {total}")
        if mode == "wb":  # a fresh start: keep what guards a later resume of these bytes
            validator = resp.headers.get("ETag") or resp.headers.get("Last-Modified")
            if validator and not validator.startswith("W/"):  # a weak ETag cannot guard a byte range
                _validator_path(part).write_text(validator)
            else:
                _validator_path(part).unlink(missing_ok=True)
        got = 0
        with (
            open(part, mode) as f,
            tqdm(
                total=total,
                initial=have,
                unit="B",
                unit_scale=True,
                unit_divisor=1024,
                desc=part.name[:-5],
                disable=not progress,
                leave=False,
            ) as bar,
        ):
            while True:
                try:
                    chunk = resp.read(CHUNK)
                except (TimeoutError, OSError, http.client.HTTPException) as e:
                    raise _Transient(
                        f"connection lost after {have + got} bytes ({type(e).__name__}: {e})", reached=True
                    ) from None
                if not chunk:
                    break
                f.write(chunk)
                got += len(chunk)
                bar.update(len(chunk))
        if length is not None and got < length:
            raise _Transient(f"short read: got {got} of {length} bytes", reached=True)


def _check_file(
    path: Path, expected_size: int | None, sha256: str | None, verify: Callable[[Path], None] | None
) -> str | None:
    """None if ``path`` passes every given check, else what is wrong."""
    size = path.stat().st_size
    if expected_size is not None and size != expected_size:
        return f"size mismatch: expected {expected_size} bytes, got {size}"
    if sha256 is not None:
        got = sha256_file(path)
        if got != sha256.lower():
            return f"sha256 mismatch: expected {sha256.lower()}, got {got}"
    if verify is not None:
        try:
            verify(path)
        except (ValueError, OSError) as e:  # DataError is a ValueError
            return f"content check failed: {e}"
    return None


def _masked(f):
    """Every DownloadError out of ``f(url, ...)`` with the URL's secrets masked (messages quote the URL,
    its host and urllib's reasons)."""

    @functools.wraps(f)
    def wrapper(url: str, *args, **kwargs):
        try:
            return f(url, *args, **kwargs)
        except DownloadError as e:
            raise DownloadError(mask(str(e), url)) from None

    return wrapper


def _drop_cached(dest: Path, part: Path) -> None:
    for stale in (dest, part, _validator_path(part), record_path(dest)):
        stale.unlink(missing_ok=True)


def _drop_other_source(dest: Path, part: Path, url: str) -> None:
    """A partial download of another URL is not resumed (the bytes of two files would be spliced)."""
    import json

    try:
        record = json.loads(record_path(dest).read_text())
        other = isinstance(record, dict) and record.get("url_sha256") != url_digest(url)
    except (OSError, ValueError):
        other = False
    if other:
        _drop_cached(dest, part)


@_masked
def fetch(
    url: str,
    dest: str | os.PathLike,
    *,
    expected_size: int | None = None,
    sha256: str | None = None,
    retries: int = 3,
    timeout: float = 30.0,
    progress: bool = True,
    backoff: float = 0.5,
    verify: Callable[[Path], None] | None = None,
    base_url_key: str = "download.<source>.base_url",
) -> Path:
    """Download ``url`` to ``dest`` (skipped when ``dest`` already passes the checks) and return ``dest``.

    ``retries``: extra attempts after transient failures (5xx, 429, timeouts, resets, short reads),
    sleeping ``backoff * 2**k`` s in between. ``verify(path)`` may raise ValueError/OSError to reject
    the content (e.g. a header check); it runs on the complete ``.part`` before the rename.
    ``base_url_key`` names the config key the offline message tells the user to change.
    Raises DownloadError (404 and verification failures at once, without retrying).
    """
    try:
        scheme = urllib.parse.urlsplit(url).scheme
    except ValueError as e:  # e.g. "Invalid IPv6 URL" for a "[" in it
        raise DownloadError(f"{url}: not a valid URL ({e})") from None  # masked by _masked
    if scheme not in ("http", "https", "file"):  # e.g. a typo in base_url
        raise DownloadError(f"{url}: not a valid URL: expected http://, https:// or file://")
    dest = Path(dest)
    part = dest.with_name(dest.name + ".part")
    _drop_other_source(dest, part, url)
    if dest.is_file():
        problem = cache_problem(dest, url) or _check_file(dest, expected_size, sha256, verify)
        if problem is None:
            return dest
        print(f"download: the cached {dest} is fetched again: {problem}", file=sys.stderr)
        _drop_cached(dest, part)  # a stale or corrupt copy: fetch it again
    make_dir(dest.parent)
    reached, last = False, ""
    for attempt in range(retries + 1):
        if attempt:
            time.sleep(min(backoff * 2 ** (attempt - 1), MAX_BACKOFF_S))
        try:
            _attempt(url, part, expected_size, timeout, progress, sha256)
            break
        except _Transient as e:
            reached, last = reached or e.reached, str(e)
        except _Unreachable as e:
            if not reached:  # never got through: retrying will not help, tell the user what to do
                raise DownloadError(offline_message(url, e.args[0] if e.args else e, base_url_key)) from None
            last = f"connection failed: {e}"
    else:
        msg = f"{url}: giving up after {retries + 1} attempts (retries={retries}); last error: {last}"
        if part.is_file():
            msg += f". The partial file {part} is kept and resumed on the next run"
        if not reached:
            msg += ". " + offline_message(url, last, base_url_key)
        raise DownloadError(msg)
    _validator_path(part).unlink(missing_ok=True)
    problem = _check_file(part, expected_size, sha256, verify)
    if problem is not None:
        part.unlink()
        raise DownloadError(
            f"{url} -> {dest}: {problem} (the download was deleted; if the source changed, check the base_url)"
        )
    record_path(dest).unlink(missing_ok=True)  # no record of other bytes beside dest, ever
    os.replace(part, dest)  # atomic on one file system: dest is either absent or complete
    write_record(dest, url)
    return dest
