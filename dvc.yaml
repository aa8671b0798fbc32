# The stage graph (README: `dvc dag`). Every path between stages is a DVC-tracked file or directory.
#
# Nothing here names a dataset or a drive: the loops run over params.yaml's `dvc_foreach`, which
# `n2c dataset add|sync` and `n2c drive add` derive from `datasets` (every stage refuses to run when the
# two disagree). A per-drive stage depends on its drive's directory and on its dataset's vehicle folder
# (the signal map and every DBC it names), so editing a map reruns exactly the stages that map feeds.
# A user's drives (data/raw/<dataset>/<drive>/, `dvc add`-ed) are never a stage output.
stages:
  simulate:
    cmd: python stages/simulate.py
    deps:
      - stages/_params.py
      - stages/simulate.py
      - pipeline/__init__.py
      - pipeline/core/__init__.py
      - pipeline/core/arrow_capsule.py
      - pipeline/core/atomic.py
      - pipeline/core/startup.py
      - pipeline/dbc
      - pipeline/frames/__init__.py
      - pipeline/frames/schema.py
      - pipeline/project/__init__.py
      - pipeline/project/dataset_config.py
      - pipeline/sim
      - pipeline/udacity/__init__.py
      - pipeline/udacity/format.py
      - pipeline/udacity/geodesy.py
      - pipeline/vehicle/__init__.py
      - pipeline/vehicle/signal_map.py
      - pipeline/video/__init__.py
      - pipeline/video/codec.py
      - pipeline/video/frame_store.py
      - ${simulate.kia_vehicle}
      - ${simulate.udacity_vehicle}
    params:
      - simulate
    outs:
      - data/sim

  decode:
    foreach: ${dvc_foreach.can_drives}
    do:
      cmd: python stages/decode.py ${item.dataset} ${item.drive}
      deps:
        - stages/_params.py
        - stages/decode.py
        - pipeline/__init__.py
        - pipeline/core/__init__.py
        - pipeline/core/arrow_capsule.py
        - pipeline/core/atomic.py
        - pipeline/core/startup.py
        - pipeline/dbc
        - pipeline/frames
        - pipeline/ingest/__init__.py
        - pipeline/ingest/decode_files.py
        - pipeline/ingest/drive.py
        - pipeline/ingest/inspect.py
        - pipeline/project/__init__.py
        - pipeline/project/dataset_config.py
        - pipeline/quality
        - pipeline/vehicle/__init__.py
        - pipeline/vehicle/dbcs.py
        - pipeline/vehicle/signal_map.py
        - ${item.vehicle}
        - ${item.raw}
      params:
        - datasets.${item.dataset}.vehicle
        - datasets.${item.dataset}.source
      outs:
        - data/decoded/${item.dataset}/drive=${item.drive}

  timeline:
    foreach: ${dvc_foreach.can_drives}
    do:
      cmd: python stages/timeline.py ${item.dataset} ${item.drive}
      deps:
        - stages/_params.py
        - stages/timeline.py
        - pipeline/__init__.py
        - pipeline/core/__init__.py
        - pipeline/core/atomic.py
        - pipeline/core/startup.py
        - pipeline/project/__init__.py
        - pipeline/project/dataset_config.py
        - pipeline/timeline/__init__.py
        - pipeline/timeline/channels.py
        - pipeline/timeline/drive.py
        - pipeline/timeline/resample.py
        - pipeline/vehicle/__init__.py
        - pipeline/vehicle/signal_map.py
        - pipeline/video/__init__.py
        - pipeline/video/frame_store.py
        - ${item.vehicle}
        - ${item.raw}
        - data/decoded/${item.dataset}/drive=${item.drive}
      params:
        - timeline
        - datasets.${item.dataset}.vehicle
      outs:
        - data/timeline/${item.dataset}/drive=${item.drive}

  camera_frames:
    foreach: ${dvc_foreach.can_drives}
    do:
      cmd: python stages/camera_frames.py ${item.dataset} ${item.drive}
      deps:
        - stages/_params.py
        - stages/camera_frames.py
        - pipeline/__init__.py
        - pipeline/core/__init__.py
        - pipeline/core/atomic.py
        - pipeline/core/startup.py
        - pipeline/project/__init__.py
        - pipeline/project/dataset_config.py
        - pipeline/video/__init__.py
        - pipeline/video/codec.py
        - pipeline/video/frame_store.py
        - ${item.raw}
      params:
        - camera_frames
      outs:
        - data/frames/${item.dataset}/drive=${item.drive}

  udacity_timeline:
    foreach: ${dvc_foreach.udacity_drives}
    do:
      cmd: python stages/udacity_timeline.py ${item.dataset} ${item.drive}
      deps:
        - stages/_params.py
        - stages/udacity_timeline.py
        - pipeline/__init__.py
        - pipeline/core/__init__.py
        - pipeline/core/atomic.py
        - pipeline/core/startup.py
        - pipeline/project/__init__.py
        - pipeline/project/dataset_config.py
        - pipeline/timeline/__init__.py
        - pipeline/timeline/channels.py
        - pipeline/timeline/resample.py
        - pipeline/udacity/__init__.py
        - pipeline/udacity/bagdump.py
        - pipeline/udacity/export.py
        - pipeline/udacity/format.py
        - pipeline/udacity/geodesy.py
        - pipeline/udacity/rosbag_read.py
        - pipeline/vehicle/__init__.py
        - pipeline/vehicle/signal_map.py
        - pipeline/video/__init__.py
        - pipeline/video/frame_store.py
        - ${item.vehicle}
        - ${item.raw}
      params:
        - timeline
        - datasets.${item.dataset}.vehicle
        - udacity_bags.stamp
        - udacity_bags.topics
        - udacity_bags.camera_topics
      outs:
        - data/timeline/${item.dataset}/drive=${item.drive}

  udacity_camera_frames:
    foreach: ${dvc_foreach.udacity_drives}
    do:
      cmd: python stages/udacity_camera_frames.py ${item.dataset} ${item.drive}
      deps:
        - stages/_params.py
        - stages/udacity_camera_frames.py
        - pipeline/__init__.py
        - pipeline/core/__init__.py
        - pipeline/core/atomic.py
        - pipeline/core/startup.py
        - pipeline/project/__init__.py
        - pipeline/project/dataset_config.py
        - pipeline/udacity/__init__.py
        - pipeline/udacity/export.py
        - pipeline/udacity/format.py
        - pipeline/udacity/rosbag_read.py
        - pipeline/video/__init__.py
        - pipeline/video/frame_store.py
        - ${item.raw}
      params:
        - camera_frames
        - udacity_bags.stamp
        - udacity_bags.camera_topics
      outs:
        - data/frames/${item.dataset}/drive=${item.drive}

  windows:
    foreach: ${dvc_foreach.datasets}
    do:
      cmd: python stages/windows.py ${key}
      deps:
        - stages/_params.py
        - stages/windows.py
        - pipeline/__init__.py
        - pipeline/core/__init__.py
        - pipeline/core/atomic.py
        - pipeline/core/startup.py
        - pipeline/dataset/__init__.py
        - pipeline/dataset/build.py
        - pipeline/dataset/norm.py
        - pipeline/dataset/splits.py
        - pipeline/dataset/windows.py
        - pipeline/project/__init__.py
        - pipeline/project/dataset_config.py
        - pipeline/timeline/__init__.py
        - pipeline/timeline/channels.py
        - pipeline/timeline/resample.py
        - pipeline/timeline/runs.py
        - pipeline/vehicle/__init__.py
        - pipeline/vehicle/signal_map.py
        - data/timeline/${key}
      params:
        - windows
        - datasets.${key}.drives
        - datasets.${key}.test_drives
        - timeline.rate_hz
      outs:
        - data/windows/${key}

  quality:
    cmd: python stages/quality.py
    deps:
      - stages/_params.py
      - stages/quality.py
      - pipeline/__init__.py
      - pipeline/core/__init__.py
      - pipeline/core/atomic.py
      - pipeline/core/startup.py
      - pipeline/frames/__init__.py
      - pipeline/frames/schema.py
      - pipeline/ingest/__init__.py
      - pipeline/ingest/inspect.py
      - pipeline/project/__init__.py
      - pipeline/project/dataset_config.py
      - pipeline/quality
      - pipeline/timeline/__init__.py
      - pipeline/timeline/channels.py
      - pipeline/timeline/resample.py
      - pipeline/vehicle/__init__.py
      - pipeline/vehicle/dbcs.py
      - pipeline/vehicle/signal_map.py
      - data/decoded
      - data/timeline
      - data/frames
    params:
      - datasets
    outs:
      - reports/quality:
          cache: false
          persist: true   # replaced as a whole by the stage once complete: a failed run keeps the old report

  drive_plots:
    foreach: ${dvc_foreach.datasets}
    do:
      cmd: python stages/drive_plots.py ${key}
      deps:
        - stages/_params.py
        - stages/drive_plots.py
        - pipeline/__init__.py
        - pipeline/core/__init__.py
        - pipeline/core/atomic.py
        - pipeline/core/startup.py
        - pipeline/project/__init__.py
        - pipeline/project/dataset_config.py
        - pipeline/report/__init__.py
        - pipeline/report/drive_plots.py
        - pipeline/video/__init__.py
        - pipeline/video/codec.py
        - pipeline/video/frame_store.py
        - ${item.raw}
        - data/timeline/${key}
      params:
        - datasets.${key}
      outs:
        - reports/drives/${key}:
            cache: false
            persist: true

  # ---- models: windows and frames are their only inputs; a model is one file (pipeline.models.load)
  train:
    matrix:
      dataset: ${dvc_foreach.dataset_names}
      net: ${train.controller.nets}
      loss: ${train.controller.losses}
    cmd: python stages/train.py ${item.dataset} ${item.net} ${item.loss}
    deps:
      - stages/_params.py
      - stages/train.py
      - pipeline/__init__.py
      - pipeline/core/__init__.py
      - pipeline/core/atomic.py
      - pipeline/core/startup.py
      - pipeline/dataset/__init__.py
      - pipeline/dataset/norm.py
      - pipeline/dataset/sequence_batches.py
      - pipeline/dataset/splits.py
      - pipeline/dataset/windows.py
      - pipeline/learn/__init__.py
      - pipeline/learn/jobs.py
      - pipeline/learn/curves.py
      - pipeline/learn/loop.py
      - pipeline/learn/parallel.py
      - pipeline/models
      - pipeline/project/__init__.py
      - pipeline/project/dataset_config.py
      - pipeline/timeline/__init__.py
      - pipeline/timeline/channels.py
      - pipeline/timeline/resample.py
      - pipeline/timeline/runs.py
      - pipeline/vehicle/__init__.py
      - pipeline/vehicle/signal_map.py
      - data/windows/${item.dataset}
    params:
      - train.seed
      - train.threads
      - train.device
      - train.workers
      - train.parallel
      - train.controller.epochs
      - train.controller.patience
      - train.controller.batch_size
      - train.controller.lr
      - train.controller.decay
      - train.controller.adam_eps
      - train.controller.huber_delta
      - train.controller.validation
      - train.controller.augment
      - train.controller.features
      - train.controller.by_dataset
      - train.controller.net.${item.net}
    outs:
      - models/${item.dataset}/${item.net}-${item.loss}.pt
    metrics:
      - reports/train/${item.dataset}/${item.net}-${item.loss}/metrics.json:
          cache: false
    plots:
      - reports/train/${item.dataset}/${item.net}-${item.loss}/plots/metrics:
          cache: false
          x: step

  train_plain:
    matrix:
      dataset: ${dvc_foreach.dataset_names}
      net: ${train.controller.plain.nets}
      loss: ${train.controller.plain.losses}
    cmd: python stages/train.py ${item.dataset} ${item.net} ${item.loss} plain
    deps:
      - stages/_params.py
      - stages/train.py
      - pipeline/__init__.py
      - pipeline/core/__init__.py
      - pipeline/core/atomic.py
      - pipeline/core/startup.py
      - pipeline/dataset/__init__.py
      - pipeline/dataset/norm.py
      - pipeline/dataset/sequence_batches.py
      - pipeline/dataset/splits.py
      - pipeline/dataset/windows.py
      - pipeline/learn/__init__.py
      - pipeline/learn/jobs.py
      - pipeline/learn/curves.py
      - pipeline/learn/loop.py
      - pipeline/learn/parallel.py
      - pipeline/models
      - pipeline/project/__init__.py
      - pipeline/project/dataset_config.py
      - pipeline/timeline/__init__.py
      - pipeline/timeline/channels.py
      - pipeline/timeline/resample.py
      - pipeline/timeline/runs.py
      - pipeline/vehicle/__init__.py
      - pipeline/vehicle/signal_map.py
      - data/windows/${item.dataset}
    params:
      - train.seed
      - train.threads
      - train.device
      - train.workers
      - train.parallel
      - train.controller.epochs
      - train.controller.patience
      - train.controller.batch_size
      - train.controller.lr
      - train.controller.decay
      - train.controller.adam_eps
      - train.controller.huber_delta
      - train.controller.validation
      - train.controller.augment
      - train.controller.by_dataset
      - train.controller.net.${item.net}
    outs:
      - models/${item.dataset}/${item.net}-${item.loss}-plain.pt
    metrics:
      - reports/train/${item.dataset}/${item.net}-${item.loss}-plain/metrics.json:
          cache: false
    plots:
      - reports/train/${item.dataset}/${item.net}-${item.loss}-plain/plots/metrics:
          cache: false
          x: step

  train_seed:
    matrix:
      dataset: ${dvc_foreach.dataset_names}
      net: ${train.controller.reseed.nets}
      loss: ${train.controller.reseed.losses}
      seed: ${train.controller.reseed.seeds}
    cmd: python stages/train.py ${item.dataset} ${item.net} ${item.loss} seed=${item.seed}
    deps:
      - stages/_params.py
      - stages/train.py
      - pipeline/__init__.py
      - pipeline/core/__init__.py
      - pipeline/core/atomic.py
      - pipeline/core/startup.py
      - pipeline/dataset/__init__.py
      - pipeline/dataset/norm.py
      - pipeline/dataset/sequence_batches.py
      - pipeline/dataset/splits.py
      - pipeline/dataset/windows.py
      - pipeline/learn/__init__.py
      - pipeline/learn/jobs.py
      - pipeline/learn/curves.py
      - pipeline/learn/loop.py
      - pipeline/learn/parallel.py
      - pipeline/models
      - pipeline/project/__init__.py
      - pipeline/project/dataset_config.py
      - pipeline/timeline/__init__.py
      - pipeline/timeline/channels.py
      - pipeline/timeline/resample.py
      - pipeline/timeline/runs.py
      - pipeline/vehicle/__init__.py
      - pipeline/vehicle/signal_map.py
      - data/windows/${item.dataset}
    params:
      - train.threads
      - train.device
      - train.workers
      - train.parallel
      - train.controller.epochs
      - train.controller.patience
      - train.controller.batch_size
      - train.controller.lr
      - train.controller.decay
      - train.controller.adam_eps
      - train.controller.huber_delta
      - train.controller.validation
      - train.controller.augment
      - train.controller.features
      - train.controller.by_dataset
      - train.controller.net.${item.net}
    outs:
      - models/${item.dataset}/${item.net}-${item.loss}-seed${item.seed}.pt
    metrics:
      - reports/train/${item.dataset}/${item.net}-${item.loss}-seed${item.seed}/metrics.json:
          cache: false
    plots:
      - reports/train/${item.dataset}/${item.net}-${item.loss}-seed${item.seed}/plots/metrics:
          cache: false
          x: step

  train_image:
    matrix:
      dataset: ${dvc_foreach.vision_datasets}
      net: ${train.vision.nets}
    cmd: python stages/train_image.py ${item.dataset} ${item.net}
    deps:
      - stages/_params.py
      - stages/train_image.py
      - pipeline/__init__.py
      - pipeline/core/__init__.py
      - pipeline/core/atomic.py
      - pipeline/core/startup.py
      - pipeline/dataset/__init__.py
      - pipeline/dataset/image_data.py
      - pipeline/dataset/norm.py
      - pipeline/dataset/splits.py
      - pipeline/learn/__init__.py
      - pipeline/learn/jobs.py
      - pipeline/learn/curves.py
      - pipeline/learn/loop.py
      - pipeline/learn/parallel.py
      - pipeline/models
      - pipeline/project/__init__.py
      - pipeline/project/dataset_config.py
      - pipeline/timeline/__init__.py
      - pipeline/timeline/channels.py
      - pipeline/vehicle/__init__.py
      - pipeline/vehicle/signal_map.py
      - pipeline/video/__init__.py
      - pipeline/video/frame_store.py
      - data/timeline/${item.dataset}
      - data/frames/${item.dataset}
    params:
      - train.seed
      - train.threads
      - train.device
      - datasets.${item.dataset}.drives
      - datasets.${item.dataset}.test_drives
      - train.vision.targets
      - train.vision.epochs
      - train.vision.patience
      - train.vision.batch_size
      - train.vision.lr
      - train.vision.decay
      - train.vision.adam_eps
      - train.vision.frame_stride
      - train.vision.precise_bn
      - train.vision.validation
      - train.vision.augment
      - train.vision.by_dataset
      - train.vision.by_net.${item.net}
      - train.vision.net.${item.net}
    outs:
      - models/${item.dataset}/${item.net}.pt
      - data/validation/${item.dataset}/${item.net}.parquet  # its predictions on the validation blocks
    metrics:
      - reports/train/${item.dataset}/${item.net}/metrics.json:
          cache: false
    plots:
      - reports/train/${item.dataset}/${item.net}/plots/metrics:
          cache: false
          x: step

  baselines:
    foreach: ${dvc_foreach.datasets}
    do:
      cmd: python stages/baselines.py ${key}
      deps:
        - stages/_params.py
        - stages/baselines.py
        - pipeline/__init__.py
        - pipeline/core/__init__.py
        - pipeline/core/atomic.py
        - pipeline/core/startup.py
        - pipeline/dataset/__init__.py
        - pipeline/dataset/image_data.py
        - pipeline/dataset/norm.py
        - pipeline/dataset/splits.py
        - pipeline/dataset/windows.py
        - pipeline/learn/__init__.py
        - pipeline/learn/jobs.py
        - pipeline/learn/loop.py
        - pipeline/learn/parallel.py
        - pipeline/models
        - pipeline/project/__init__.py
        - pipeline/project/dataset_config.py
        - pipeline/timeline/__init__.py
        - pipeline/timeline/channels.py
        - pipeline/timeline/resample.py
        - pipeline/timeline/runs.py
        - pipeline/vehicle/__init__.py
        - pipeline/vehicle/signal_map.py
        - pipeline/video/__init__.py
        - pipeline/video/frame_store.py
        - data/windows/${key}
        - data/timeline/${key}
        - data/frames/${key}
      params:
        - datasets.${key}
        - train.vision.targets
        - train.controller.validation
      outs:
        - models/${key}/baselines

  train_tracking:                   # the tracking N2C of each closed-loop dataset (hindsight samples of its timelines)
    foreach: ${dvc_foreach.closed_loop_datasets}
    do:
      cmd: python stages/train_tracking.py ${key}
      deps:
        - stages/_params.py
        - stages/train_tracking.py
        - pipeline/__init__.py
        - pipeline/core/__init__.py
        - pipeline/core/atomic.py
        - pipeline/core/startup.py
        - pipeline/dataset/__init__.py
        - pipeline/dataset/norm.py
        - pipeline/dataset/splits.py
        - pipeline/dataset/tracking.py
        - pipeline/learn/__init__.py
        - pipeline/learn/jobs.py
        - pipeline/learn/curves.py
        - pipeline/learn/loop.py
        - pipeline/learn/parallel.py
        - pipeline/learn/tracking.py
        - pipeline/models
        - pipeline/project/__init__.py
        - pipeline/project/dataset_config.py
        - pipeline/timeline/__init__.py
        - pipeline/timeline/channels.py
        - pipeline/timeline/resample.py
        - pipeline/timeline/runs.py
        - pipeline/vehicle/__init__.py
        - pipeline/vehicle/signal_map.py
        - data/timeline/${key}
      params:
        - train.seed
        - train.device
        - train.tracking
        - timeline.rate_hz
        - datasets.${key}.drives
        - datasets.${key}.test_drives
      outs:
        - models/${key}/tracking.pt
      metrics:
        - reports/train/${key}/tracking/metrics.json:
            cache: false
      plots:
        - reports/train/${key}/tracking/plots/metrics:
            cache: false
            x: step

  predict:
    foreach: ${dvc_foreach.datasets}
    do:
      cmd: python stages/predict.py ${key}
      deps:
        - stages/_params.py
        - stages/predict.py
        - pipeline/__init__.py
        - pipeline/control
        - pipeline/core/__init__.py
        - pipeline/core/atomic.py
        - pipeline/core/startup.py
        - pipeline/dataset/__init__.py
        - pipeline/dataset/image_data.py
        - pipeline/dataset/norm.py
        - pipeline/dataset/splits.py
        - pipeline/evaluate/__init__.py
        - pipeline/evaluate/predict.py
        - pipeline/models
        - pipeline/project/__init__.py
        - pipeline/project/dataset_config.py
        - pipeline/timeline/__init__.py
        - pipeline/timeline/channels.py
        - pipeline/timeline/resample.py
        - pipeline/timeline/runs.py
        - pipeline/vehicle/__init__.py
        - pipeline/vehicle/signal_map.py
        - pipeline/video/__init__.py
        - pipeline/video/frame_store.py
        - models/${key}
        - data/timeline/${key}
        - data/frames/${key}
      params:
        - datasets.${key}.drives
        - datasets.${key}.test_drives
        - train.threads
      outs:
        - data/predictions/${key}

  evaluate:
    foreach: ${dvc_foreach.datasets}
    do:
      cmd: python stages/evaluate.py ${key}
      deps:
        - stages/_params.py
        - stages/evaluate.py
        - pipeline/__init__.py
        - pipeline/control
        - pipeline/core/__init__.py
        - pipeline/core/atomic.py
        - pipeline/core/startup.py
        - pipeline/dataset/__init__.py
        - pipeline/dataset/norm.py
        - pipeline/dataset/splits.py
        - pipeline/evaluate/__init__.py
        - pipeline/evaluate/metrics.py
        - pipeline/evaluate/open_loop.py
        - pipeline/evaluate/predict.py
        - pipeline/models
        - pipeline/project/__init__.py
        - pipeline/project/dataset_config.py
        - pipeline/timeline/__init__.py
        - pipeline/timeline/channels.py
        - pipeline/timeline/resample.py
        - pipeline/timeline/runs.py
        - pipeline/vehicle/__init__.py
        - pipeline/vehicle/signal_map.py
        - models/${key}
        - data/predictions/${key}
        - data/timeline/${key}
        - ${item.raw}
      params:
        - datasets.${key}.drives
        - datasets.${key}.test_drives
        - evaluate
      outs:
        - data/evaluation/${key}
        - reports/evaluation/${key}.json:
            cache: false

  closed_loop_gains:                 # the PID gains searched in closed loop on the training routes (no net involved)
    foreach: ${dvc_foreach.closed_loop_datasets}
    do:
      cmd: python stages/closed_loop_gains.py ${key}
      deps:
        - stages/_params.py
        - stages/closed_loop_gains.py
        - pipeline/__init__.py
        - pipeline/control
        - pipeline/core/__init__.py
        - pipeline/core/atomic.py
        - pipeline/core/fork_pool.py
        - pipeline/core/startup.py
        - pipeline/dataset/__init__.py
        - pipeline/dataset/splits.py
        - pipeline/evaluate/__init__.py
        - pipeline/evaluate/closed_loop.py
        - pipeline/evaluate/closed_loop_metrics.py
        - pipeline/evaluate/closed_loop_plots.py
        - pipeline/evaluate/closed_loop_tune.py
        - pipeline/models
        - pipeline/project/__init__.py
        - pipeline/project/dataset_config.py
        - pipeline/sim
        - pipeline/vehicle/__init__.py
        - pipeline/vehicle/signal_map.py
        - ${item.vehicle}
        - data/sim/${key}
      params:
        - datasets.${key}.drives
        - datasets.${key}.test_drives
        - closed_loop.dt_s
        - closed_loop.tune
        - evaluate.pairs.trackers
      outs:
        - data/pid_gains/${key}.json

  closed_loop:
    foreach: ${dvc_foreach.closed_loop_datasets}
    do:
      cmd: python stages/closed_loop.py ${key}
      deps:
        - stages/_params.py
        - stages/closed_loop.py
        - pipeline/__init__.py
        - pipeline/control
        - pipeline/core/__init__.py
        - pipeline/core/atomic.py
        - pipeline/core/fork_pool.py
        - pipeline/core/startup.py
        - pipeline/dataset/__init__.py
        - pipeline/dataset/norm.py
        - pipeline/dataset/splits.py
        - pipeline/evaluate/__init__.py
        - pipeline/evaluate/closed_loop.py
        - pipeline/evaluate/closed_loop_metrics.py
        - pipeline/evaluate/closed_loop_plots.py
        - pipeline/evaluate/closed_loop_tune.py
        - pipeline/models
        - pipeline/project/__init__.py
        - pipeline/project/dataset_config.py
        - pipeline/sim
        - pipeline/timeline/__init__.py
        - pipeline/timeline/channels.py
        - pipeline/vehicle/__init__.py
        - pipeline/vehicle/signal_map.py
        - ${item.vehicle}
        - models/${key}
        - data/sim/${key}
        - data/pid_gains/${key}.json
      params:
        - datasets.${key}.drives
        - datasets.${key}.test_drives
        - closed_loop
        - evaluate.pairs.trackers
      outs:
        - data/closed_loop/${key}
        - reports/evaluation/closed_loop_${key}.json:
            cache: false

  report:
    cmd: python stages/report.py
    deps:
      - stages/_params.py
      - stages/report.py
      - pipeline/__init__.py
      - pipeline/core/__init__.py
      - pipeline/core/atomic.py
      - pipeline/core/startup.py
      - pipeline/evaluate/__init__.py
      - pipeline/evaluate/metrics.py
      - pipeline/project/__init__.py
      - pipeline/project/dataset_config.py
      - pipeline/report/__init__.py
      - pipeline/report/build.py
      - pipeline/report/figures.py
      - pipeline/report/paper_tables.py
      - pipeline/report/tables.py
      - reports/evaluation
      - data/predictions
      - data/closed_loop
      - data/validation
      - reports/train
    params:
      - profile
      - closed_loop.datasets
      - report
      - datasets
    outs:
      - reports/metrics:
          cache: false
          persist: true   # rebuilt aside and swapped in whole: a failed run keeps the last tables
      - reports/plots:
          cache: false
          persist: true
      - reports/README.md:
          cache: false
          persist: true

metrics:
  - reports/quality/summary.json
  - reports/metrics

plots:
  - reports/plots/figures            # the PNGs (per-output bars, noise curves, time series)
  - reports/plots/noise:             # RMSE against the input-noise sigma, one CSV per dataset, net, loss
      template: linear
      x: sigma
      y: rmse
  - reports/plots/series:            # predicted and recorded over a test drive, one CSV per target
      template: linear
      x: t_s
      y: [recorded, predicted]
