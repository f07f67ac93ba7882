"""Error types. Every message names the file (or config key), the field and what was expected."""

from __future__ import annotations


class LibeamsnetError(Exception):
    """Base class: the CLI prints these as one clean line instead of a traceback."""


class ConfigError(LibeamsnetError, ValueError):
    """A bad value in params.yaml (or an override)."""

    def __init__(self, where: str, field: str, problem: str):
        self.where, self.field, self.problem = where, field, problem
        super().__init__(f"{where}: {field}: {problem}")


class DataError(LibeamsnetError, ValueError):
    """A data file that is missing, truncated, of the wrong shape/dtype or holds bad values."""

    def __init__(self, path, field: str, problem: str):
        self.path, self.field, self.problem = str(path), field, problem
        super().__init__(f"{path}: {field}: {problem}")


class DownloadError(LibeamsnetError, OSError):
    """A remote file could not be fetched (after retries) or failed verification."""
