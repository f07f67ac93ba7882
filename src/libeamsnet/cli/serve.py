"""Serve the registry's models over HTTP (strict JSON, checked before it starts).

Usage: libeamsnet serve --pattern missing-2-4 [--pattern missing-1-2-3 ...] [--alias champion]
       [--host 127.0.0.1] [--port 5001] [--max-request-mb 8] [--tracking-uri sqlite:///mlruns/mlflow.db]

One pattern: POST /invocations; several: POST /invocations/<pattern>; GET /health. The body is MLflow's
scoring JSON (dataframe_split or dataframe_records with the model's named columns). docs/usage.md.
"""

from __future__ import annotations

from .common import base_parser, selected_patterns


def main(argv=None):
    p = base_parser(__doc__.splitlines()[0], prog="libeamsnet serve")
    p.add_argument("--pattern", dest="patterns", action="append", default=None, help="repeatable (default: patterns)")
    p.add_argument("--alias", default="champion", help="the registry alias to serve (default: champion)")
    p.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=5001)
    p.add_argument("--max-request-mb", type=float, default=8.0, help="larger bodies get HTTP 413")
    p.add_argument("--tracking-uri", default=None, help="the store (default: tracking.uri / MLFLOW_TRACKING_URI)")
    a = p.parse_args(argv)

    from ..config import read_params
    from ..deploy.serving import ServeError, check_port, load_models, make_app
    from ..mlops.store import check_reachable, load_config, require_existing_store, resolve_uri

    raw = read_params(a.params, a.overrides, missing_ok=a.params == p.get_default("params"))
    patterns = selected_patterns(raw, a.patterns, f"{a.params} / --pattern")
    if not 0 < a.port < 65536:
        raise ServeError(f"--port {a.port}: expected 1..65535")
    check_port(a.host, a.port)
    uri = a.tracking_uri or resolve_uri(load_config(raw))
    require_existing_store(uri, "serve")
    check_reachable(uri)
    from mlflow import MlflowClient

    models = load_models(MlflowClient(uri, registry_uri=uri), patterns, a.alias)
    import uvicorn

    routes = "/invocations" if len(models) == 1 else "/invocations/<pattern>"
    print(
        f"serving {', '.join(f'{m.pattern} v{m.version}' for m in models)} ({a.alias}) on http://{a.host}:{a.port}{routes}"
    )
    uvicorn.run(make_app(models, int(a.max_request_mb * 2**20)), host=a.host, port=a.port, log_level="warning")
