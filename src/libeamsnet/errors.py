"""Error types. Every message names the file (or config key), the field and what was expected."""

from __future__ import annotations

from contextlib import contextmanager

from .uris import redact


class LibeamsnetError(Exception):
    """Base class: the CLI prints these as one clean line instead of a traceback."""


class ConfigError(LibeamsnetError, ValueError):
    """A bad value in params.yaml (or an override). The problem text is redacted: it often quotes the
    value, and a tracking or storage URI's value may hold a password."""

    def __init__(self, where: str, field: str, problem: str):
        self.where, self.field, self.problem = where, field, redact(problem)
        super().__init__(f"{where}: {field}: {self.problem}")


@contextmanager
def config_section(where: str | None = None, prefix: str = ""):
    """Re-raise a ConfigError of the block under the caller's section: ``where`` replaces its place (None
    keeps it), ``prefix`` goes before its field (``akit`` + ``train`` -> ``akit.train``), so a nested
    dataclass's check reports the key as the user writes it in params.yaml."""
    try:
        yield
    except ConfigError as e:
        field = f"{prefix}.{e.field}".lstrip(".") if prefix else e.field
        raise ConfigError(e.where if where is None else where, field, e.problem) from None


class DataError(LibeamsnetError, ValueError):
    """A data file that is missing, truncated, of the wrong shape/dtype or holds bad values."""

    def __init__(self, path, field: str, problem: str):
        self.path, self.field, self.problem = str(path), field, problem
        super().__init__(f"{path}: {field}: {problem}")


class DownloadError(LibeamsnetError, OSError):
    """A remote file could not be fetched (after retries) or failed verification."""
