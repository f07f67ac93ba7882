"""The ASGI app of ``libeamsnet serve`` driven directly: routes, sizes, the 413 a client can read."""

import asyncio
import json

import pandas as pd

from libeamsnet.deploy.serving import DRAIN_FACTOR, Served, make_app


class Echo:
    """A stand-in pyfunc: predicts the frame's first column doubled."""

    def predict(self, frame):
        return pd.DataFrame({"b1": frame.iloc[:, 0] * 2.0})


def call(app, path, chunks, method="POST", length=None):
    """Run one request; returns (status, body, chunks the app read)."""
    headers = [] if length is None else [(b"content-length", str(length).encode())]
    scope = {"type": "http", "path": path, "method": method, "headers": headers}
    read, sent = [0], []

    async def receive():
        i = read[0]
        read[0] += 1
        return {"type": "http.request", "body": chunks[i] if i < len(chunks) else b"", "more_body": i + 1 < len(chunks)}

    async def send(msg):
        sent.append(msg)

    asyncio.run(app(scope, receive, send))
    return sent[0]["status"], json.loads(sent[1]["body"]), read[0]


def app(max_bytes=1000):
    return make_app([Served("missing-2-4", "3", Echo())], max_bytes)


def test_a_small_request_is_answered_by_the_model():
    body = json.dumps({"dataframe_split": {"columns": ["a"], "data": [[1.5], [2.0]]}}).encode()
    status, got, _ = call(app(), "/invocations", [body[:10], body[10:]])
    assert status == 200 and got["predictions"] == [{"b1": 3.0}, {"b1": 4.0}] and got["model_version"] == "3"


def test_an_oversized_body_is_read_to_its_end_before_the_413():
    chunks = [b"x" * 500] * 10  # 5x the limit: within the drain, so the client can read its 413
    status, got, read = call(app(), "/invocations", chunks, length=5000)
    assert status == 413 and "1000 bytes" in got["error"]
    assert read == len(chunks), "the app answered while the client was still sending"


def test_a_huge_declared_body_is_refused_without_reading_it():
    status, _, read = call(app(), "/invocations", [b"x"], length=DRAIN_FACTOR * 1000 + 1)
    assert status == 413 and read == 0


def test_an_endless_body_is_cut_after_the_drain():
    chunks = [b"x" * 1000] * (DRAIN_FACTOR * 3)  # no content-length (chunked): read no further than the drain
    status, _, read = call(app(), "/invocations", chunks)
    assert status == 413 and read <= DRAIN_FACTOR + 1


def test_unknown_routes_and_patterns_are_404_with_the_route_to_use():
    status, got, _ = call(app(), "/health", [], method="GET")
    assert status == 200 and got["models"] == {"missing-2-4": "3"}
    status, got, _ = call(app(), "/invocations/missing-1-3", [b"{}"])
    assert status == 404 and "missing-2-4" in got["error"]
    status, got, _ = call(app(), "/predict", [b"{}"])
    assert status == 404 and "POST /invocations" in got["error"]
