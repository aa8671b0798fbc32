# The `tiny` profile: seconds of driving and tiny images, for the end-to-end tests (tests/e2e_repo.py).
# Overrides on top of params.yaml (the smoke profile), so a broken dvc.yaml cannot land.
# Roads: the `mixed` scenario and road seeds of params.yaml, as 600 m roads.
simulate:
  kia:
    train_01: {scenario: mixed, seed: 11, duration_s: 25, start_utc: "2020-06-01T09:00:00Z", road_seed: 3106, length_m: 600}
    train_02: {scenario: mixed, seed: 12, duration_s: 20, start_utc: "2020-06-01T10:00:00Z", road_seed: 3213, length_m: 600, outages: [{start_s: 10.0, duration_s: 0.8}]}
    test_01: {scenario: mixed, seed: 21, duration_s: 20, start_utc: "2020-06-02T09:00:00Z", road_seed: 3002, length_m: 600}
  udacity:
    train_01: {scenario: mixed, seed: 31, duration_s: 20, start_utc: "2016-11-18T19:00:00Z", road_seed: 3302, length_m: 600}
    test_01: {scenario: mixed, seed: 32, duration_s: 15, start_utc: "2016-11-19T19:00:00Z", road_seed: 3015, length_m: 600}
  udacity_export:
    camera: {width: 64, height: 32}
  recording:
    camera: {width: 64, height: 32}
    render_workers: 2               # exercise the camera's process pool from the real stage script
camera_frames:
  width: 32
  height: 16
train:
  controller:
    nets: [lstm5, conv]             # a recurrent and a convolutional net (conv_lstm: unit tests only)
    lr: 0.001                       # at the smoke 0.008, ~50 iterations on the tiny drives left KIA LSTM-5 at a
                                    # constant (throttle std 0.21x the recorded; 0.93x at 0.001, RMSE 0.093 -> 0.033)
    epochs: 8                       # enough to learn more than a constant: test_no_net_predicts_a_constant
                                    # (1 epoch: predicted throttle std 0.14x the recorded; 8: 0.84x for Conv)
    validation: {block_s: 4.0, val_every: 3, gap_windows: 1}
  tracking:                         # the tracking N2C keeps smoke's 40 epochs (0.3 s here; with 10 PP+TN left the lane)
    validation: {block_s: 4.0, val_every: 3}
  vision:
    epochs: 1
    by_net: {pilotnet: {epochs: 1}}
    frame_stride: 2
    by_dataset: {udacity: {frame_stride: 2}}
    validation: {block_s: 4.0, val_every: 3, gap_s: 0.5}
closed_loop:
  tune: {seed: 0, budget: 4}        # 4 candidates per tracker on the tiny routes (smoke: 12); the e2e checks
                                    # are about the stage's wiring, not the gains
  noise_seeds: [1]                  # one noisy run per PID pair (smoke: 3)
