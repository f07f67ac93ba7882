# The libeamsnet pipeline: download -> synthesize -> window -> train -> evaluate -> summarize/promote, and outage.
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

  train:                     # every pattern's network in one run (a stack: docs/training.md)
    cmd: python pipelines/train.py --windows data/windows --out models --metrics metrics/train.json
    deps:
      - pipelines/train.py
      - src/libeamsnet/cli/train.py
      - src/libeamsnet/models
      - src/libeamsnet/data/datamodule.py
      - src/libeamsnet/data/windows.py
      - data/windows
    params:
      - patterns
      - model
      - train
      - window.length
      - tracking.enabled
    outs:
      - models:
          persist: true        # models/stack/last.ckpt for `train.resume: true` after an interrupted run
    metrics:
      - metrics/train.json:
          cache: false

  evaluate:                  # every pattern in one process (docs/training.md); logs + registers in MLflow
    cmd: python pipelines/evaluate.py --windows data/windows --models models --out metrics/eval --plots metrics/plots/speed --estimates data/eval --headline metrics/eval_test.json
    deps:
      - pipelines/evaluate.py
      - src/libeamsnet/cli/evaluate.py
      - src/libeamsnet/evaluation/evaluate.py
      - src/libeamsnet/evaluation/linear.py
      - src/libeamsnet/models/inference.py
      - src/libeamsnet/physics
      - data/windows
      - models
    params:
      - patterns
      - synthesize
      - evaluate
      - tracking.enabled
    outs:
      - data/eval
      - metrics/eval:          # every number per pattern (summarize reads them): too many for `dvc exp show`
          cache: false
    metrics:
      - metrics/eval_test.json:   # per pattern: test speed RMSE, VAF, the references' RMSE
          cache: false
    plots:
      - metrics/plots/speed:   # one plot per pattern (only the patterns of this run: the folder is rewritten)
          cache: false
          template: by_method
          x: sample
          y: speed
          y_label: speed [m/s]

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
      - metrics/eval          # after evaluate
    params:
      - patterns
      - download.source
      - tracking
      - promote
    outs:                    # not metrics: it holds the actions and data source as text
      - metrics/promotion.json:
          cache: false

  train_history:             # the history networks: missing beams from the past (docs/ekf.md "History")
    cmd: python pipelines/train_history.py --raw data/raw --beams data/beams --models models --out history_models --metrics metrics/history_train.json
    deps:
      - pipelines/train_history.py
      - src/libeamsnet/cli/train_history.py
      - src/libeamsnet/models/history.py
      - src/libeamsnet/models/dead_reckoning.py
      - src/libeamsnet/mlops/history_runs.py
      - src/libeamsnet/mlops/side_runs.py
      - data/raw
      - data/beams
      - models                 # history.memoryless: the memoryless networks' regression is an input
    params:
      - patterns
      - history
      - synthesize.tilt_deg
      - window
      - tracking
    outs:
      - history_models
    metrics:                 # uncached: DVC's run cache never skips the MLflow logging
      - metrics/history_train.json:
          cache: false

  outage:                    # contiguous outages: the filter, hybrid, history, auto and the references (docs/ekf.md);
                             # registers + promotes libeamsnet-ekf, -hybrid, -history-<pattern> (docs/mlflow.md)
    cmd: python pipelines/outage.py --raw data/raw --beams data/beams --windows data/windows --models models --history history_models --out metrics/outage
    deps:
      - pipelines/outage.py
      - src/libeamsnet/cli/outage.py
      - src/libeamsnet/evaluation/outage.py
      - src/libeamsnet/evaluation/outage_run.py
      - src/libeamsnet/evaluation/auto.py
      - src/libeamsnet/nav
      - src/libeamsnet/mlops/outage_runs.py
      - src/libeamsnet/mlops/side_runs.py
      - src/libeamsnet/mlops/segment_flavor.py
      - src/libeamsnet/mlops/segment_registry.py
      - src/libeamsnet/mlops/registry.py
      - data/raw
      - data/beams
      - data/windows
      - models
      - history_models
    params:
      - outage
      - ekf
      - synthesize
      - window
      - tracking
      - promote
      - download.source
    outs:                    # every output is uncached: DVC's run cache never skips the MLflow logging
      - metrics/outage/summary.json:   # every estimator, pattern, duration and split
          cache: false
      - metrics/outage/auto_rule.json: # predict --method auto: which method per pattern and time since the outage began
          cache: false
    metrics:
      - metrics/outage/headline.json:
          cache: false
      - metrics/outage/health.json:
          cache: false
    plots:
      - metrics/outage/curves:   # per pattern: RMS speed error against the time since the outage began
          cache: false
          template: by_method
          x: seconds
          y: rms_speed_error
          y_label: RMS speed error [m/s]
      - metrics/outage/envelope.csv:
          cache: false
          x: seconds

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
