# The libeamsnet pipeline: download -> synthesize -> window -> train@<pattern> -> evaluate@<pattern>.
# Every stage reads its section of params.yaml; `dvc repro` reruns only what changed.
stages:
  download:
    cmd: python pipelines/download.py --out data/raw
    deps:
      - pipelines/download.py
      - src/libeamsnet/sources.py
      - src/libeamsnet/download.py
      - src/libeamsnet/simulator.py
      - src/libeamsnet/rawdata.py
    params:
      - download
      - simulator
    outs:
      - data/raw

  synthesize:
    cmd: python pipelines/synthesize.py --raw data/raw --out data/beams
    deps:
      - pipelines/synthesize.py
      - src/libeamsnet/errormodel.py
      - data/raw
    params:
      - synthesize
    outs:
      - data/beams

  window:
    cmd: python pipelines/window.py --raw data/raw --beams data/beams --out data/windows --summary metrics/window_summary.json
    deps:
      - pipelines/window.py
      - src/libeamsnet/windowing.py
      - data/raw
      - data/beams
    params:
      - window
    outs:
      - data/windows
    metrics:
      - metrics/window_summary.json:
          cache: false
