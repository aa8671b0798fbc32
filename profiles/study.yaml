# The `study` profile: enough simulated KIA driving (5 x 10 min of training drives, 2 x 5 min of test
# drives) and epochs for LSTM-5 to learn more than the mean predictor.
# About 75 s an epoch on 2 CPU cores (12 epochs: 15 min; all 60 at most 75 min). Run only what it is for,
# in a clone of its own (predict@kia would train every kia model first):
#   n2c profile apply study && dvc repro train@kia-lstm5-huber && python -m bench.study_eval
# Roads: the `mixed` scenario, as in params.yaml (pipeline/sim/road.py), one road seed per drive;
# length_m: a road longer than the drive covers.
datasets:
  kia:
    drives: [train_01, train_02, train_03, train_04, train_05, test_01, test_02]
simulate:
  kia:
    train_01: {scenario: mixed, seed: 11, duration_s: 600, start_utc: "2020-06-01T09:00:00Z", road_seed: 3106, length_m: 9000, style: normal, lighting: sunny}
    train_02: {scenario: mixed, seed: 12, duration_s: 600, start_utc: "2020-06-01T10:00:00Z", road_seed: 3213, length_m: 9000, style: calm, lighting: shadows}
    train_03: {scenario: mixed, seed: 13, duration_s: 600, start_utc: "2020-06-02T09:00:00Z", road_seed: 3401, length_m: 9000, style: sporty, lighting: overcast}
    train_04: {scenario: mixed, seed: 14, duration_s: 600, start_utc: "2020-06-02T10:00:00Z", road_seed: 3402, length_m: 9000, style: normal, lighting: shadows}
    train_05: {scenario: mixed, seed: 15, duration_s: 600, start_utc: "2020-06-03T09:00:00Z", road_seed: 3403, length_m: 9000, style: calm, lighting: sunny}
    test_01: {scenario: mixed, seed: 21, duration_s: 300, start_utc: "2020-06-05T09:00:00Z", road_seed: 3002, style: normal, lighting: overcast}
    test_02: {scenario: mixed, seed: 22, duration_s: 300, start_utc: "2020-06-05T10:00:00Z", road_seed: 3011, style: sporty, lighting: sunny}
train:
  controller:
    epochs: 60                      # LSTM-5 converges well before (early stopping below)
    patience: 8                     # stop after 8 epochs without a better validation loss
  tracking:
    epochs: 100                     # the tracking N2C on 5 x 10 min of driving (early stopping)
    patience: 10
