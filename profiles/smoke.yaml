# The `smoke` profile (the default): params.yaml's own value of every key another profile overrides.
# `n2c profile apply NAME` first puts these back for the keys the current profile set, then merges
# profiles/NAME.yaml, so profiles never stack; `n2c profile apply smoke` returns to the default.
# Keep it equal to params.yaml (tests/test_profiles.py checks it covers every profile's keys and matches).
datasets:
  kia:
    drives: [train_01, train_02, test_01]
simulate:
  kia:
    train_01: {scenario: mixed, seed: 11, duration_s: 150, start_utc: "2020-06-01T09:00:00Z", road_seed: 3106, style: normal, lighting: sunny}
    train_02: {scenario: mixed, seed: 12, duration_s: 120, start_utc: "2020-06-01T10:00:00Z", road_seed: 3213, style: calm, lighting: overcast, outages: [{start_s: 60.0, duration_s: 0.8}]}
    test_01: {scenario: mixed, seed: 21, duration_s: 120, start_utc: "2020-06-02T09:00:00Z", road_seed: 3002, style: normal, lighting: overcast}
  udacity:
    train_01: {scenario: mixed, seed: 31, duration_s: 120, start_utc: "2016-11-18T19:00:00Z", road_seed: 3302, style: sporty, lighting: sunny}
    test_01: {scenario: mixed, seed: 32, duration_s: 90, start_utc: "2016-11-19T19:00:00Z", road_seed: 3015, style: normal, lighting: sunny}
  udacity_export:
    camera: {width: 200, height: 66}
  recording:
    camera: {width: 200, height: 66}
    render_workers: null
camera_frames:
  width: 200
  height: 66
train:
  controller:
    nets: [lstm5, conv_lstm, conv]
    lr: 0.008
    epochs: 8
    patience: 4
    validation: {block_s: 20.0, val_every: 5, gap_windows: 1}
  tracking:
    epochs: 40
    patience: 8
    validation: {block_s: 20.0, val_every: 5}
  vision:
    epochs: 12
    patience: 4
    lr: 0.003
    frame_stride: 8
    by_dataset: {udacity: {frame_stride: 4}}
    by_net: {pilotnet: {lr: 0.0015, epochs: 16, patience: 5}}
    validation: {block_s: 10.0, val_every: 5, gap_s: 1.0}
    net:
      vision: {input_hw: [33, 100], base_filters: 16, n_modules: 4, blocks_per_module: 1, pool_hw: [1, 6], dropout: 0.3}
      vision2: {input_hw: [33, 100], base_filters: 16, n_modules: 4, blocks_per_module: 1, pool_hw: [1, 6], dropout: 0.3, frame_lag: 4}
closed_loop:
  tune: {seed: 0, budget: 12}
  noise_seeds: [1, 2, 3]
