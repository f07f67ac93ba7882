"""Store URIs (MLflow tracking stores, Optuna storages): the scheme, the sqlite file, and redaction.

Every message, tag or param that shows a URI passes it through ``redact`` first: a password in
``postgresql://user:secret@host/db`` is never printed or logged.
"""

from __future__ import annotations

import re
from pathlib import Path

DB_SCHEMES = ("sqlite", "postgresql", "mysql", "mssql")
REMOTE_SCHEMES = ("http", "https", "databricks")


def scheme(uri: str) -> str:
    """'postgresql+psycopg2://h/db' -> 'postgresql'; 'journal:path' -> 'journal'; '' for no scheme."""
    s = uri.strip()
    return s.split(":", 1)[0].split("+")[0].lower() if ":" in s else ""


def sqlite_path(uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` URI (relative as written), None for other URIs."""
    if scheme(uri) != "sqlite":
        return None
    rest = uri.strip().split(":", 1)[1]
    if not rest.startswith("///"):
        return None  # sqlite:// (in memory) - no file
    path = rest[3:].split("?", 1)[0]
    return Path(path) if path else None


# scheme://user:<secret>@host...: the secret runs to the LAST "@" of the URI (an unencoded "/", "#", "?"
# or "@" in a password is accepted by SQLAlchemy and urllib, so the netloc cannot be trusted to end at
# the first "/"); an "@" later in the path masks more than the password, never less. Found anywhere in a
# text (a message, a repr), so a URI is a run of non-blank characters.
_USERINFO = re.compile(r"([A-Za-z][\w+.-]*://[^:/?#@\s]*:)(\S*)@")
_SECRET_QUERY = re.compile(r"(?i)([?&;](?:password|passwd|pwd|secret|token|sig|signature|[\w-]*key)=)[^&;#\s'\"]*")


def redact(uri: str) -> str:
    """``postgresql://user:secret@host/db`` -> ``postgresql://user:***@host/db``; also the values of
    ``password=``, ``token=``, ``sig=``, ``*key=`` ... query parameters. Works on text, not on a parse, so a
    URI that urllib refuses (or splits at a "/" inside the password), or one inside a longer text, is
    masked too."""
    return _SECRET_QUERY.sub(r"\1***", _USERINFO.sub(lambda m: f"{m.group(1)}***@", str(uri)))


def mask(text: str, uri: str) -> str:
    """``text`` (e.g. an error message that quotes ``uri``, its host or an exception about it) with every
    secret of ``uri`` replaced by ``***``."""
    secrets = [m.group(2) for m in _USERINFO.finditer(str(uri))]
    secrets += [q.group(0).split("=", 1)[1] for q in _SECRET_QUERY.finditer(str(uri))]
    for secret in sorted((x for x in secrets if x), key=len, reverse=True):
        text = text.replace(secret, "***")
    return text
