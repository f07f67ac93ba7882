"""Store URIs (MLflow tracking stores, Optuna storages): the scheme, the sqlite file, and redaction.

Every message, tag or param that shows a URI passes it through ``redact`` first: a password in
``postgresql://user:secret@host/db`` is never printed or logged.
"""

from __future__ import annotations

from pathlib import Path
from urllib.parse import urlsplit, urlunsplit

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


def redact(uri: str) -> str:
    """``postgresql://user:secret@host/db`` -> ``postgresql://user:***@host/db``; also a password given
    as a ``password=`` query parameter. Anything that does not parse is returned as it is."""
    try:
        parts = urlsplit(uri)
        password = parts.password
    except ValueError:
        return uri
    if password:
        parts = parts._replace(netloc=parts.netloc.replace(f":{password}@", ":***@", 1))
    if "password=" in parts.query.lower():
        query = "&".join("password=***" if q.lower().startswith("password=") else q for q in parts.query.split("&"))
        parts = parts._replace(query=query)
    return urlunsplit(parts) if (password or parts.query != urlsplit(uri).query) else uri
