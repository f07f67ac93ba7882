"""uris.redact / uris.mask: no password or token of a store or download URI is ever shown."""

from __future__ import annotations

import pytest

from libeamsnet.uris import mask, redact


@pytest.mark.parametrize(
    "uri, shown",
    [
        ("postgresql://u:sec@h/db", "postgresql://u:***@h/db"),
        (
            "postgresql://u:se/cret@h:5432/db",
            "postgresql://u:***@h:5432/db",
        ),  # "/" in the password (SQLAlchemy takes it)
        ("postgresql://u:p@ss#w?d@h/db", "postgresql://u:***@h/db"),
        ("postgresql://u:sec@[h/db", "postgresql://u:***@[h/db"),  # urllib refuses to parse this one
        ("mysql://h/db?password=x&charset=utf8", "mysql://h/db?password=***&charset=utf8"),
        ("https://h/f?sig=abc&token=t&api_key=k&se=2", "https://h/f?sig=***&token=***&api_key=***&se=2"),
        ("sqlite:///mlruns/mlflow.db", "sqlite:///mlruns/mlflow.db"),
        ("http://127.0.0.1:5000", "http://127.0.0.1:5000"),
        ("postgresql://user@h/db", "postgresql://user@h/db"),
        ("journal:/tmp/journal.log", "journal:/tmp/journal.log"),
    ],
)
def test_redact(uri, shown):
    assert redact(uri) == shown


def test_mask_replaces_the_secrets_wherever_a_message_quotes_them():
    uri = "https://bob:hunter2@mirror.example/x?token=t0ken"
    msg = f"cannot reach bob:hunter2@mirror.example to download {uri} (hunter2 refused)"
    out = mask(msg, uri)
    assert "hunter2" not in out and "t0ken" not in out and out.count("***") == 4


def test_redact_finds_uris_inside_a_text():
    text = "{'uri': 'postgresql://u:s3cr/et@h/db', 'to': 'me@example.org'} and mysql://a:b@c/d?password=p"
    out = redact(text)
    assert "s3cr" not in out and ":b@" not in out and "password=p" not in out and "me@example.org" in out
