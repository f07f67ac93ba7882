# The libeamsnet pipeline: download -> synthesize -> window -> train@<pattern> -> evaluate@<pattern>.
# Every stage reads its section of params.yaml; `dvc repro` reruns only what changed.
stages:
  download:
    cmd: python pipelines/download.py --out data/raw
    deps:
      - pipelines/download.py
      - src/libeamsnet/cli/download.py
      - src/libeamsnet/data/sources.py
      - src/libeamsnet/data/download.py
      - src/libeamsnet/data/rawdata.py
      - src/libeamsnet/simulator
    params:
      - download
      - simulator
    outs:
      - data/raw

  synthesize:
    cmd: python pipelines/synthesize.py --raw data/raw --out data/beams
    deps:
      - pipelines/synthesize.py
      - src/libeamsnet/cli/synthesize.py
      - src/libeamsnet/physics/beams.py
      - data/raw
    params:
      - synthesize
    outs:
      - data/beams

  window:
    cmd: python pipelines/window.py --raw data/raw --beams data/beams --out data/windows --summary metrics/window_summary.json
    deps:
      - pipelines/window.py
      - src/libeamsnet/cli/window.py
      - src/libeamsnet/data/windowing.py
      - data/raw
      - data/beams
    params:
      - window
    outs:
      - data/windows
    metrics:
      - metrics/window_summary.json:
          cache: false

  train:
    foreach: ${patterns}
    do:
      cmd: python pipelines/train.py --pattern ${item} --windows data/windows --out models/${item}
      deps:
        - pipelines/train.py
        - src/libeamsnet/cli/train.py
        - src/libeamsnet/models
        - src/libeamsnet/data/datamodule.py
        - src/libeamsnet/data/windows.py
        - data/windows
      params:
        - model
        - train
        - window.length
        - tracking.enabled
      outs:
        - models/${item}/mlflow_run.json
        - models/${item}/model.ckpt
        - models/${item}/last.ckpt:
            persist: true    # kept for `train.resume: true` after an interrupted run
      metrics:
        - models/${item}/train_metrics.json:
            cache: false

  evaluate:
    foreach: ${patterns}
    do:
      cmd: python pipelines/evaluate.py --pattern ${item} --windows data/windows --model models/${item}/model.ckpt --out metrics/eval/${item}
      deps:
        - pipelines/evaluate.py
        - src/libeamsnet/cli/evaluate.py
        - src/libeamsnet/evaluation/evaluate.py
        - src/libeamsnet/models/inference.py
        - src/libeamsnet/physics
        - data/windows
        - models/${item}/model.ckpt
        - models/${item}/mlflow_run.json
      params:
        - synthesize
        - evaluate
        - tracking.enabled
      outs:
        - metrics/eval/${item}/estimates.npz
      metrics:
        - metrics/eval/${item}/metrics.json:
            cache: false
      plots:
        - metrics/eval/${item}/speed.csv:
            cache: false

  summarize:
    cmd: python pipelines/summarize.py --params params.yaml --metrics metrics/eval --out metrics/summary
    deps:
      - pipelines/summarize.py
      - src/libeamsnet/cli/summarize.py
      - src/libeamsnet/evaluation/summary.py
      - metrics/eval
    params:
      - patterns
    outs:
      - metrics/summary.csv:
          cache: false
      - metrics/summary.md:
          cache: false
    plots:
      - metrics/summary_bars.csv:
          cache: false
          template: bar_horizontal
          x: test_vaf
          y: variant
      - metrics/summary_bars.png:
          cache: false

  promote:
    cmd: python pipelines/promote.py --params params.yaml --models models --out metrics/promotion.json
    always_changed: true     # its effect (the registry's aliases, the parent runs) is outside DVC's outputs
    deps:
      - pipelines/promote.py
      - src/libeamsnet/cli/promote.py
      - src/libeamsnet/mlops/promotion.py
      - src/libeamsnet/mlops/registry.py
      - metrics/eval          # after every evaluate@<pattern>
    params:
      - patterns
      - download.source
      - tracking
    metrics:
      - metrics/promotion.json:
          cache: false

plots:
  - test VAF per variant:
      template: bar_horizontal
      x: test_vaf
      y:
        metrics/summary_bars.csv: variant
  - test RMSE % per variant:
      template: bar_horizontal
      x: test_rmse_pct
      y:
        metrics/summary_bars.csv: variant
  - test speed missing-1-2:
      template: linear
      x: sample
      y:
        metrics/eval/missing-1-2/speed.csv: [reference, libeamsnet, mmse, ls4]
  - test speed missing-1-3:
      template: linear
      x: sample
      y:
        metrics/eval/missing-1-3/speed.csv: [reference, libeamsnet, mmse, ls4]
  - test speed missing-1-4:
      template: linear
      x: sample
      y:
        metrics/eval/missing-1-4/speed.csv: [reference, libeamsnet, mmse, ls4]
  - test speed missing-2-3:
      template: linear
      x: sample
      y:
        metrics/eval/missing-2-3/speed.csv: [reference, libeamsnet, mmse, ls4]
  - test speed missing-2-4:
      template: linear
      x: sample
      y:
        metrics/eval/missing-2-4/speed.csv: [reference, libeamsnet, mmse, ls4]
  - test speed missing-3-4:
      template: linear
      x: sample
      y:
        metrics/eval/missing-3-4/speed.csv: [reference, libeamsnet, mmse, ls4]
  - test speed missing-1-2-3:
      template: linear
      x: sample
      y:
        metrics/eval/missing-1-2-3/speed.csv: [reference, libeamsnet, mmse, ls4]
  - test speed missing-1-2-4:
      template: linear
      x: sample
      y:
        metrics/eval/missing-1-2-4/speed.csv: [reference, libeamsnet, mmse, ls4]
  - test speed missing-1-3-4:
      template: linear
      x: sample
      y:
        metrics/eval/missing-1-3-4/speed.csv: [reference, libeamsnet, mmse, ls4]
  - test speed missing-2-3-4:
      template: linear
      x: sample
      y:
        metrics/eval/missing-2-3-4/speed.csv: [reference, libeamsnet, mmse, ls4]
