"""``libeamsnet serve``: a small HTTP server for the registry's models, checked before it starts.

One pattern (``POST /invocations``) or several (``POST /invocations/<pattern>``: the router), each the
version an alias names (``models:/libeamsnet-<pattern>@champion``). Requests are MLflow's scoring
JSON (``dataframe_split``, ``dataframe_records``); answers are strict JSON (NaN and inf as null),
``{"predictions": [{column: value, ...}, ...]}``. A body over ``max_bytes`` gets 413, anything the
model cannot take 400 with one line naming what is wrong; ``GET /health`` names the versions served.

Why not only ``mlflow models serve``: it answers NaN as a bare ``NaN`` (not JSON), has no request size
limit, and a port in use, a missing model or alias end in its tracebacks. It still works for every
model (docs/usage.md); this server is the checked, strict one.
"""

from __future__ import annotations

import json
import math
import socket
from dataclasses import dataclass

from ..errors import LibeamsnetError
from ..mlops.registry import model_name
from ..uris import redact

DRAIN_FACTOR = 16  # an oversized body is read (and dropped) up to this many times the limit, then cut


class ServeError(LibeamsnetError):
    """The server cannot start: a store, model, alias or port problem (one line)."""


@dataclass
class Served:
    pattern: str
    version: str
    model: object  # mlflow.pyfunc.PyFuncModel


def check_port(host: str, port: int) -> None:
    """Free, or ServeError: binding says so in milliseconds (uvicorn would fail after the model load)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError as e:
            raise ServeError(
                f"port {port} on {host} cannot be used ({e.strerror}): choose another with --port"
            ) from None


def load_models(client, patterns: list[str], alias: str) -> list[Served]:
    """Each pattern's ``alias`` version, checked (model, alias) before anything is loaded."""
    import mlflow.artifacts
    import mlflow.pyfunc
    from mlflow.exceptions import MlflowException

    found = []
    for p in patterns:
        name = model_name(p)
        try:
            rm = client.get_registered_model(name)
        except MlflowException:
            raise ServeError(f"no registered model {name} in {redact(client.tracking_uri)} (dvc repro first)") from None
        try:
            v = client.get_model_version_by_alias(name, alias)
        except MlflowException:
            have = sorted(rm.aliases or {})
            raise ServeError(f"{name} has no alias {alias!r} (its aliases: {', '.join(have) or 'none'})") from None
        found.append((p, v.version, client.get_model_version_download_uri(name, v.version)))
    # each version's artifact location, downloaded with this client's store: a models:/ URI would be
    # resolved through the process-wide registry URI (./mlflow.db unless set), whatever the client's store
    local = [
        mlflow.artifacts.download_artifacts(artifact_uri=src, tracking_uri=client.tracking_uri) for *_, src in found
    ]
    return [Served(p, ver, mlflow.pyfunc.load_model(path)) for (p, ver, _), path in zip(found, local)]


def strict(obj):
    """NaN / inf -> None, recursively: JSON has no NaN."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict(v) for v in obj]
    return obj


def frame_of(body: dict):
    """MLflow's scoring JSON -> a DataFrame (ValueError naming the problem)."""
    import pandas as pd

    if not isinstance(body, dict):
        raise ValueError("the body must be a JSON object with dataframe_split or dataframe_records")
    if "dataframe_split" in body:
        s = body["dataframe_split"]
        if not isinstance(s, dict) or "data" not in s:
            raise ValueError("dataframe_split must be an object with columns and data")
        return pd.DataFrame(s["data"], columns=s.get("columns"))
    if "dataframe_records" in body:
        if not isinstance(body["dataframe_records"], list):
            raise ValueError("dataframe_records must be a list of objects")
        return pd.DataFrame.from_records(body["dataframe_records"])
    raise ValueError(f"expected dataframe_split or dataframe_records, got the keys {sorted(body)[:5]}")


def answer(served: Served, raw: bytes) -> tuple[int, dict]:
    """(HTTP status, JSON body) for one request to ``served``."""
    from mlflow.exceptions import MlflowException

    try:
        frame = frame_of(json.loads(raw))
        out = served.model.predict(frame)
    except (ValueError, TypeError) as e:  # bad JSON, a frame pandas cannot build
        return 400, {"error": f"{served.pattern}: bad request: {' '.join(str(e).split())[:500]}"}
    except MlflowException as e:  # the model's one-line verdict (flavor.check_frame) or MLflow's schema check
        return 400, {"error": str(e.message).strip().splitlines()[-1][:500]}
    return 200, strict({"predictions": out.to_dict(orient="records"), "model_version": served.version})


def make_app(models: list[Served], max_bytes: int):
    """The ASGI app (plain ASGI: no framework beyond uvicorn)."""
    by_pattern = {m.pattern: m for m in models}

    async def send_json(send, status: int, body: dict) -> None:
        data = json.dumps(body, allow_nan=False).encode()
        headers = [(b"content-type", b"application/json"), (b"content-length", str(len(data)).encode())]
        await send({"type": "http.response.start", "status": status, "headers": headers})
        await send({"type": "http.response.body", "body": data})

    async def app(scope, receive, send):
        if scope["type"] != "http":
            return
        path, method = scope["path"].rstrip("/"), scope["method"]
        if path in ("/health", "/ping") and method == "GET":
            return await send_json(send, 200, {"status": "ok", "models": {p: m.version for p, m in by_pattern.items()}})
        target = path[len("/invocations/") :] if path.startswith("/invocations/") else None
        served = by_pattern.get(target) if target else (models[0] if len(models) == 1 else None)
        if not (path.startswith("/invocations") and method == "POST"):
            return await send_json(send, 404, {"error": f"no route {method} {path} (POST /invocations, GET /health)"})
        if served is None:
            return await send_json(send, 404, {"error": f"serving {sorted(by_pattern)}: POST /invocations/<pattern>"})
        length = dict(scope["headers"]).get(b"content-length", b"0")
        if length.isdigit() and int(length) > DRAIN_FACTOR * max_bytes:  # not worth reading: 413 at once
            return await send_json(send, 413, {"error": f"request body over {max_bytes} bytes"})
        body, more = bytearray(), True
        while more and len(body) <= max_bytes:
            msg = await receive()
            body += msg.get("body", b"")
            more = msg.get("more_body", False)
        if len(body) > max_bytes:
            # read on (and drop) up to DRAIN_FACTOR x the limit before answering: a 413 sent while the
            # client still writes closes the socket under it, and the client sees a broken pipe, not the 413
            seen = len(body)
            while more and seen <= DRAIN_FACTOR * max_bytes:
                msg = await receive()
                seen += len(msg.get("body", b""))
                more = msg.get("more_body", False)
            return await send_json(send, 413, {"error": f"request body over {max_bytes} bytes"})
        status, out = answer(served, bytes(body))
        await send_json(send, status, out)

    return app
