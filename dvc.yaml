# The stage graph (README: `dvc dag`). Every path between stages is a DVC-tracked file or directory.
stages:
  simulate:
    cmd: python stages/simulate.py
    deps:
      - stages/simulate.py
      - stages/_params.py
      - pipeline/__init__.py
      - pipeline/_startup.py
      - pipeline/atomic.py
      - pipeline/features.py
      - pipeline/frames/__init__.py
      - pipeline/frames/schema.py
      - pipeline/sim
      - pipeline/timeline.py
      - pipeline/udacity.py
      - pipeline/vehicles.py
      - pipeline/video.py
      - dbc/kia_soul_ev/kia_soul_ev.dbc
      - dbc/kia_soul_ev/vehicle.yaml
      - dbc/lincoln_mkz/vehicle.yaml
    params:
      - simulate
    outs:
      - data/raw

  decode:
    foreach: ${datasets.kia.drives}
    do:
      cmd: python stages/decode.py kia ${item}
      deps:
        - stages/decode.py
        - stages/_params.py
        - pipeline/__init__.py
        - pipeline/_startup.py
        - pipeline/atomic.py
        - pipeline/dataset.py
        - pipeline/dbc
        - pipeline/decode_files.py
        - pipeline/features.py
        - pipeline/frames
        - pipeline/vehicles.py
        - dbc/kia_soul_ev/kia_soul_ev.dbc
        - dbc/kia_soul_ev/vehicle.yaml
        - data/raw/kia/${item}/can.log
      params:
        - datasets.kia.vehicle
      outs:
        - data/decoded/kia/drive=${item}

  timeline:
    foreach: ${datasets.kia.drives}
    do:
      cmd: python stages/timeline.py kia ${item}
      deps:
        - stages/timeline.py
        - stages/_params.py
        - pipeline/__init__.py
        - pipeline/_startup.py
        - pipeline/atomic.py
        - pipeline/dataset.py
        - pipeline/features.py
        - pipeline/timeline.py
        - pipeline/vehicles.py
        - pipeline/video.py
        - dbc/kia_soul_ev/vehicle.yaml
        - data/decoded/kia/drive=${item}
        - data/raw/kia/${item}/front.frames.csv
        - data/raw/kia/${item}/gnss.csv
      params:
        - timeline
      outs:
        - data/timeline/kia/drive=${item}

  udacity_timeline:
    foreach: ${datasets.udacity.drives}
    do:
      cmd: python stages/udacity_timeline.py ${item}
      deps:
        - stages/udacity_timeline.py
        - stages/_params.py
        - pipeline/__init__.py
        - pipeline/_startup.py
        - pipeline/atomic.py
        - pipeline/dataset.py
        - pipeline/features.py
        - pipeline/timeline.py
        - pipeline/udacity.py
        - pipeline/vehicles.py
        - pipeline/video.py
        - dbc/lincoln_mkz/vehicle.yaml
        - data/raw/udacity/${item}
      params:
        - timeline
        - datasets.udacity.vehicle
      outs:
        - data/timeline/udacity/drive=${item}

  windows:
    foreach: [kia, udacity]
    do:
      cmd: python stages/windows.py ${item}
      deps:
        - stages/windows.py
        - stages/_params.py
        - pipeline/__init__.py
        - pipeline/_startup.py
        - pipeline/atomic.py
        - pipeline/dataset.py
        - pipeline/features.py
        - pipeline/timeline.py
        - pipeline/vehicles.py
        - pipeline/windows.py
        - data/timeline/${item}
      params:
        - windows
        - datasets.${item}.test_drives
        - timeline.rate_hz
      outs:
        - data/windows/${item}

  frames:
    foreach: ${datasets.kia.drives}
    do:
      cmd: python stages/frames.py kia ${item}
      deps:
        - stages/frames.py
        - stages/_params.py
        - pipeline/__init__.py
        - pipeline/_startup.py
        - pipeline/atomic.py
        - pipeline/dataset.py
        - pipeline/features.py
        - pipeline/vehicles.py
        - pipeline/video.py
        - data/raw/kia/${item}/front.mp4
        - data/raw/kia/${item}/front.frames.csv
      params:
        - frames
      outs:
        - data/frames/kia/drive=${item}

  udacity_frames:
    foreach: ${datasets.udacity.drives}
    do:
      cmd: python stages/udacity_frames.py ${item}
      deps:
        - stages/udacity_frames.py
        - stages/_params.py
        - pipeline/__init__.py
        - pipeline/_startup.py
        - pipeline/atomic.py
        - pipeline/dataset.py
        - pipeline/features.py
        - pipeline/timeline.py
        - pipeline/udacity.py
        - pipeline/vehicles.py
        - pipeline/video.py
        - data/raw/udacity/${item}
      params:
        - frames
      outs:
        - data/frames/udacity/drive=${item}

  quality:
    cmd: python stages/quality.py
    deps:
      - stages/quality.py
      - stages/_params.py
      - pipeline/__init__.py
      - pipeline/_startup.py
      - pipeline/atomic.py
      - pipeline/dataset.py
      - pipeline/dbc
      - pipeline/decode_files.py
      - pipeline/features.py
      - pipeline/frames
      - pipeline/inspect.py
      - pipeline/quality.py
      - pipeline/sim/__init__.py
      - pipeline/sim/can_encode.py
      - pipeline/timeline.py
      - pipeline/vehicles.py
      - data/raw/kia
      - data/timeline/kia
      - data/frames/kia
      - data/timeline/udacity
      - data/frames/udacity
    params:
      - datasets
    outs:
      - reports/quality:
          cache: false

  drive_plots:
    cmd: python stages/drive_plots.py
    deps:
      - stages/drive_plots.py
      - stages/_params.py
      - pipeline/__init__.py
      - pipeline/_startup.py
      - pipeline/atomic.py
      - pipeline/plots.py
      - pipeline/video.py
      - data/timeline/kia
      - data/raw/kia
    params:
      - datasets
    outs:
      - reports/drives:
          cache: false

metrics:
  - reports/quality/summary.json
