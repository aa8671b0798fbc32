# The `paper` profile: the paper's sizes, as overrides on top of params.yaml (the smoke profile).
# ~50,000 training and ~17,000 test windows (length 50, stride 10 at 50 Hz), the paper's camera
# (1440 x 1080, stored at 400 x 400 as the paper downsamples). Hours on 2 cores; `n2c profile apply paper`.
# Roads: the `mixed` scenario, as in params.yaml (pipeline/sim/road.py), one road seed per drive;
# length_m: a road longer than the drive covers.
datasets:
  kia:
    drives: [train_01, train_02, train_03, train_04, train_05, train_06, train_07, train_08, test_01, test_02, test_03]
simulate:
  kia:
    train_01: {scenario: mixed, seed: 11, duration_s: 1250, start_utc: "2020-06-01T09:00:00Z", road_seed: 3106, length_m: 16000, style: normal, lighting: sunny}
    train_02: {scenario: mixed, seed: 12, duration_s: 1250, start_utc: "2020-06-01T10:00:00Z", road_seed: 3213, length_m: 16000, style: calm, lighting: shadows}
    train_03: {scenario: mixed, seed: 13, duration_s: 1250, start_utc: "2020-06-02T09:00:00Z", road_seed: 3401, length_m: 16000, style: sporty, lighting: overcast}
    train_04: {scenario: mixed, seed: 14, duration_s: 1250, start_utc: "2020-06-02T10:00:00Z", road_seed: 3402, length_m: 16000, style: normal, lighting: shadows}
    train_05: {scenario: mixed, seed: 15, duration_s: 1250, start_utc: "2020-06-03T09:00:00Z", road_seed: 3403, length_m: 16000, style: calm, lighting: sunny}
    train_06: {scenario: mixed, seed: 16, duration_s: 1250, start_utc: "2020-06-03T10:00:00Z", road_seed: 3404, length_m: 16000, style: sporty, lighting: sunny}
    train_07: {scenario: mixed, seed: 17, duration_s: 1250, start_utc: "2020-06-04T09:00:00Z", road_seed: 3405, length_m: 16000, style: normal, lighting: overcast}
    train_08: {scenario: mixed, seed: 18, duration_s: 1250, start_utc: "2020-06-04T10:00:00Z", road_seed: 3406, length_m: 16000, style: calm, lighting: shadows}
    test_01: {scenario: mixed, seed: 21, duration_s: 1150, start_utc: "2020-06-05T09:00:00Z", road_seed: 3002, length_m: 14000, style: normal, lighting: overcast}
    test_02: {scenario: mixed, seed: 22, duration_s: 1150, start_utc: "2020-06-05T10:00:00Z", road_seed: 3011, length_m: 14000, style: calm, lighting: sunny}
    test_03: {scenario: mixed, seed: 23, duration_s: 1150, start_utc: "2020-06-06T09:00:00Z", road_seed: 3018, length_m: 14000, style: sporty, lighting: shadows}
  recording:
    camera: {width: 1440, height: 1080}
camera_frames:
  width: 400
  height: 400
train:
  controller:
    epochs: 500                     # the paper's epochs (batch 32, lr 0.008 (Udacity 0.001: by_dataset), decay 1e-4 as in smoke)
    patience: null                  # the paper trains all epochs; the best validation epoch is kept
  tracking:
    epochs: 200                     # the tracking N2C on 8 x 21 min of driving (~500,000 samples; early stopping)
    patience: 20
  vision:
    epochs: 300                     # the paper's epochs (batch 12, lr 0.001, decay 1e-4 as in smoke)
    patience: null
    lr: 0.001                       # the paper's (smoke: 0.003 for its 12 epochs)
    by_net: {pilotnet: {lr: 0.001, epochs: 300, patience: null}}  # every net as the paper trains it
    frame_stride: 1                 # every frame
    by_dataset: {udacity: {frame_stride: 1}}  # every frame on Udacity too
    net:
      vision: {input_hw: [400, 400], base_filters: 32, n_modules: 3, blocks_per_module: 2, pool_hw: [1, 1], dropout: 0.0}  # the paper's net at its 400 x 400 input (global average pooling)
      vision2: {input_hw: [400, 400], base_filters: 32, n_modules: 3, blocks_per_module: 2, pool_hw: [1, 1], dropout: 0.0, frame_lag: 4}  # the same on frames t, t - 4 (not the paper's)
