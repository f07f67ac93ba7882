# A tiny run of the whole pipeline: these keys on top of params.yaml (the rest as there), in a scratch copy of
# the project, so the repository's outputs stay as they are. `make smoke` runs it; the tests' tiny pipelines
# use the same keys (tests/helpers/pipeline.py).
patterns: [missing-2-4, missing-1-2-3]  # two patterns: one of two missing beams, one of three
simulator:
  days:                      # a few simulated minutes: enough for every split to have windows
    train: {seconds: 240}
    test: {seconds: 60}
train:
  epochs: 1
  warmup_epochs: 0           # the default recipe warms up over 3 epochs: none in a 1-epoch run
  progress_bar: false
outage:                      # short outages that fit the 60-s validation and test days
  durations_s: [5, 10]
  lead_s: 10.0
  gap_s: 5.0
  min_outages: 2             # a 60-s validation day holds 2-3 outages
  hybrid_adapt_s: 10.0       # <= lead_s: the lead window must not reach the previous outage
history:
  epochs: 2
  lead_s: 10.0
  max_outage_s: 10.0
tracking:
  enabled: false             # no MLflow store (the tracking tests set their own)
families:                    # the trees of a tiny run: fewer rounds, one thread (the tests run two at once)
  gbt: {n_estimators: 200, early_stopping_rounds: 20, num_threads: 1}
