"""Where a from-scratch ``dvc repro`` spends its time: each stage of the default pipeline timed alone.

    python bench/stage_time.py [--recipe default] [--rounds 1] [--out bench/results/stage_time.json]

Per round: a fresh temporary copy of the project (as bench/pipeline_time.py makes it: dvc.yaml,
pipelines/, src/, params.yaml, MLflow on into the copy), then ``dvc repro --single-item <stage>`` for
each stage in pipeline order, one process each, wall clock per stage. The sum is larger than one
``dvc repro`` by DVC's own start per call (~1 s each). Medians over rounds. The interpreter imports
``libeamsnet`` from this checkout (its compiled numba kernels cached in src/libeamsnet/nav/__pycache__;
a fresh clone compiles them once, ~30 s, in the first stage that runs the filter).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from libeamsnet.io import write_json

sys.path.insert(0, str(Path(__file__).resolve().parent))
from pipeline_time import ROOT, project_copy  # noqa: E402

STAGES = ("download", "synthesize", "window", "train", "evaluate", "summarize", "promote", "train_history", "outage")


def one_round(recipe: str) -> dict[str, float]:
    env = {k: v for k, v in os.environ.items() if k not in ("MLFLOW_TRACKING_URI", "MLFLOW_REGISTRY_URI")}
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["MPLBACKEND"] = "Agg"
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        repo = project_copy(Path(tmp) / "repo", recipe)
        env["LIBEAMSNET_MLFLOW_DIR"] = str(repo)
        for stage in STAGES:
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--recipe", default="default")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--out", default=str(ROOT / "bench/results/stage_time.json"))
    a = ap.parse_args()
    rounds = [one_round(a.recipe) for _ in range(a.rounds)]
    med = {s: statistics.median(r[s] for r in rounds) for s in STAGES}
    result = {
        "command": " ".join(["python", "bench/stage_time.py", *sys.argv[1:]]),
        "recipe": a.recipe,
        "seconds": med,
        "total_s": round(sum(med.values()), 1),
        "rounds": rounds,
        "loadavg_end": os.getloadavg(),
    }
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, result)  # temp file, then rename
    print(json.dumps(med), f"total {result['total_s']} s ({out})")


if __name__ == "__main__":
    main()
