# The `study` profile: enough simulated KIA driving (5 x 10 min of training drives, 2 x 5 min of test
# drives) and epochs for LSTM-5 to learn more than the mean predictor.
# About 75 s an epoch on 2 CPU cores (12 epochs: 15 min; all 60 at most 75 min). Run only what it is for,
# in a clone of its own (predict@kia would train every kia model first):
#   n2c profile apply study && dvc repro train@kia-lstm5-huber && python -m bench.study_eval
datasets:
  kia:
    drives: [train_01, train_02, train_03, train_04, train_05, test_01, test_02]
simulate:
  kia:
    train_01: {scenario: train, seed: 11, duration_s: 600, start_utc: "2020-06-01T09:00:00Z", road_seed: 1001, style: normal, lighting: sunny}
    train_02: {scenario: train, seed: 12, duration_s: 600, start_utc: "2020-06-01T10:00:00Z", road_seed: 1101, style: calm, lighting: shadows}
    train_03: {scenario: train, seed: 13, duration_s: 600, start_utc: "2020-06-02T09:00:00Z", road_seed: 1201, style: sporty, lighting: overcast}
    train_04: {scenario: train, seed: 14, duration_s: 600, start_utc: "2020-06-02T10:00:00Z", road_seed: 1301, style: normal, lighting: shadows}
    train_05: {scenario: train, seed: 15, duration_s: 600, start_utc: "2020-06-03T09:00:00Z", road_seed: 1401, style: calm, lighting: sunny}
    test_01: {scenario: test, seed: 21, duration_s: 300, start_utc: "2020-06-05T09:00:00Z", road_seed: 2002, style: normal, lighting: overcast}
    test_02: {scenario: test, seed: 22, duration_s: 300, start_utc: "2020-06-05T10:00:00Z", road_seed: 2102, style: sporty, lighting: sunny}
train:
  controller:
    epochs: 60                      # LSTM-5 converges well before (early stopping below)
    patience: 8                     # stop after 8 epochs without a better validation loss
