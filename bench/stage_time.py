"""Where a from-scratch ``dvc repro`` spends its time: each stage of the default pipeline timed alone.

    python bench/stage_time.py [--recipe default] [--rounds 1] [--params params.yaml] [--tiny]
                               [--out bench/results/stage_time.json]

Per round: a fresh temporary copy of the project (as bench/pipeline_time.py makes it: dvc.yaml,
pipelines/, src/, params.yaml, MLflow on into the copy), then ``dvc repro --single-item <stage>`` for
each stage in pipeline order, one process each, wall clock per stage. The sum is larger than one
``dvc repro`` by DVC's own start per call (~1 s each). Medians over rounds. The interpreter imports
``libeamsnet`` from this checkout (its compiled numba kernels cached in src/libeamsnet/nav/__pycache__;
a fresh clone compiles them once, ~30 s, in the first stage that runs the filter).
Main figure (bench/harness.py schema): the stages' total seconds per round; each stage's median under
``values``. ``--tiny``: one round of the first three stages (pass a tiny ``--params``).
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import harness
from pipeline_time import PARAMS, dvc_env, project_copy


def stages() -> list[str]:
    """dvc.yaml's stages, in the file's (= the pipeline's) order."""
    import yaml

    return list(yaml.safe_load((harness.REPO / "dvc.yaml").read_text())["stages"])


def one_round(recipe: str, params: Path, names: list[str]) -> dict[str, float]:
    env, out = dvc_env(), {}
    with tempfile.TemporaryDirectory() as tmp:
        repo = project_copy(Path(tmp) / "repo", recipe, params)
        env["LIBEAMSNET_MLFLOW_DIR"] = str(repo)
        for stage in names:
            t = time.perf_counter()
            r = subprocess.run(
                [sys.executable, "-m", "dvc", "repro", "--single-item", stage],
                cwd=repo,
                env=env,
                capture_output=True,
                text=True,
            )
            out[stage] = round(time.perf_counter() - t, 1)
            if r.returncode != 0:
                sys.exit(f"stage {stage} failed:\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
            print(f"{stage}: {out[stage]} s", flush=True)
    return out


def main(argv=None) -> None:
    ap = harness.parser("stage_time", __doc__)
    ap.add_argument("--recipe", default="default")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--params", default=str(PARAMS), help="the params file the project copy runs")
    ap.add_argument("--stages", help="comma-separated, a prefix of the pipeline (default: every stage)")
    a = ap.parse_args(argv)
    if a.tiny:
        a.rounds, a.stages = 1, a.stages or "download,synthesize,window"
    names = a.stages.split(",") if a.stages else stages()
    mach = harness.machine()
    rounds = [one_round(a.recipe, Path(a.params).resolve(), names) for _ in range(a.rounds)]
    med = {s: statistics.median(r[s] for r in rounds) for s in rounds[0]}
    print(json.dumps(med))
    values = {"seconds": med, "loadavg_end_1min": os.getloadavg()[0]}
    totals = [round(sum(r.values()), 1) for r in rounds]
    harness.write(a.out, harness.record("stage_time", "s", totals, target=None, values=values, mach=mach, argv=argv))


if __name__ == "__main__":
    main()
    sys.exit(0)
