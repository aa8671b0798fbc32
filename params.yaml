# n2c parameters: every knob of every stage, grouped by stage, one comment each.
# This file is the `smoke` profile (the default: the whole `dvc repro` in minutes on 2 cores).
# Other profiles under profiles/ are overrides merged over it (`n2c profile apply paper`, `make repro PROFILE=paper`).
profile: smoke                      # name of this parameter set, recorded in the reports

datasets:                           # one entry per dataset; `dvc repro` runs every stage over every dataset and drive
  kia:                              # the simulated KIA Soul EV testbed (made by the simulate stage)
    vehicle: dbc/kia_soul_ev        # vehicle folder: signal map (vehicle.yaml) + its DBC(s)
    source: candump                 # what each drive holds: candump|asc|blf|trc|mf4|gvret|mcap (can.<ext>) or udacity
    raw: data/sim/kia               # drives are <raw>/<drive>/ (the simulator's folder; yours go to data/raw/<dataset>)
    drives: [train_01, train_02, test_01]  # the drives to process (n2c drive add appends)
    test_drives: ["test_*"]         # drive ids or patterns held out for testing (split by drive, never by window)
  udacity:                          # the Udacity car (Lincoln MKZ); its drives are udacity-driving-reader exports
    vehicle: dbc/lincoln_mkz        # vehicle folder (signal map only: the export has no CAN)
    source: udacity                 # udacity-driving-reader CSV export (steering.csv, camera.csv, center/*.jpg, ...)
    raw: data/sim/udacity           # the simulator's Udacity-format drives
    drives: [train_01, test_01]     # the drives to process
    test_drives: ["test_*"]         # held-out drives

simulate:
  kia_vehicle: dbc/kia_soul_ev      # vehicle folder (DBC + signal map + constants) the simulated testbed uses
  dt_s: 0.01                        # simulator integration step (s)
  kia:                              # simulated KIA Soul EV drives (data/sim/kia/<name>/): name -> scenario, seeds, duration,
                                    # outages: CAN logger off for [{start_s, duration_s}] (train_02: a 0.8 s gap).
                                    # Every drive is the `mixed` road scenario (pipeline/sim/road.py SCENARIOS: urban
                                    # corners and suburban sweepers, 30-60 km/h limits, stops), each on its own road
                                    # (road_seed): the test road is another road of the kind the training drives cover.
                                    # Driven part: train 30-60 km/h limits, bends both ways, stops; test_01 (3002) 30-60
                                    # km/h, ~4.6 rad of heading change, curvature to 0.028 1/m left and 0.032 right, a
                                    # stop sign and a light (tests/test_sim_routes.py checks this from the road itself)
    train_01: {scenario: mixed, seed: 11, duration_s: 150, start_utc: "2020-06-01T09:00:00Z", road_seed: 3106, style: normal, lighting: sunny}
    train_02: {scenario: mixed, seed: 12, duration_s: 120, start_utc: "2020-06-01T10:00:00Z", road_seed: 3213, style: calm, lighting: overcast, outages: [{start_s: 60.0, duration_s: 0.8}]}
    test_01: {scenario: mixed, seed: 21, duration_s: 120, start_utc: "2020-06-02T09:00:00Z", road_seed: 3002, style: normal, lighting: overcast}
  udacity_vehicle: dbc/lincoln_mkz  # vehicle folder whose constants the simulated Udacity car uses
  udacity:                          # simulated Udacity-format drives (steering.csv, camera.csv, center/*.jpg, ...);
                                    # the `mixed` scenario too, so the test drive curves (steering std ~0.4 rad)
    train_01: {scenario: mixed, seed: 31, duration_s: 120, start_utc: "2016-11-18T19:00:00Z", road_seed: 3302, style: sporty, lighting: sunny}
    test_01: {scenario: mixed, seed: 32, duration_s: 90, start_utc: "2016-11-19T19:00:00Z", road_seed: 3015, style: normal, lighting: sunny}
  udacity_export:                   # the Udacity export's streams (udacity-driving-reader bagdump layout)
    camera: {width: 200, height: 66}  # center camera size (real Udacity: 640 x 480)
    camera_hz: 20.0                 # camera rate (Hz)
    steering_hz: 50.0               # steering report rate (Hz)
    pedal_hz: 50.0                  # throttle / brake report rate (Hz)
    gps_hz: 1.0                     # GPS fix rate (Hz)
    jitter_s: 7.0e-5                # timestamp jitter, std (s), as measured on real exports
  recording:                        # sensors of the simulated testbed
    can_jitter_frac: 0.03           # CAN timestamp jitter, std as a fraction of each message's period
    drop_rate: 0.001                # share of CAN frames lost before logging
    corrupt_rate: 0.0005            # share of candump lines damaged (truncated or garbled)
    background_traffic: true        # frames on IDs the DBC does not describe
    mcap: false                     # also write can.mcap (ROS 2 can_msgs/Frame)
    camera_hz: 20.0                 # front camera frame rate (Hz)
    camera_jitter_s: 0.002          # camera timestamp jitter, std (s)
    camera: {width: 200, height: 66}  # rendered resolution (the paper's camera: 1440 x 1080)
    lighting: sunny                 # default lighting: sunny | overcast | shadows
    brightness: 1.0                 # lighting brightness factor
    gnss_hz: 10.0                   # GNSS/INS pose rate (Hz)
    gnss_noise_m: 0.03              # GNSS position noise, std (m)
    gnss_heading_noise_rad: 0.002   # INS heading noise, std (rad)
    origin_lat_deg: 35.2285         # local plane origin, latitude (deg)
    origin_lon_deg: 126.8430        # local plane origin, longitude (deg)
    render_workers: null            # camera render processes (null: one per core for drives over 1,500 frames)

udacity_bags:                       # Udacity drives given as ROS 1 bags (*.bag in the drive folder; read with rosbags)
  stamp: header                     # CSV timestamp: header (message header stamp, as bagdump) | receive (bag record time)
  topics:                           # stream -> topic (dbw_mkz driver defaults)
    steering: /vehicle/steering_report
    throttle: /vehicle/throttle_report
    brake: /vehicle/brake_report
    gear: /vehicle/gear_report
    imu: /vehicle/imu/data_raw
    gps: /vehicle/gps/fix
  camera_topics:                    # camera -> topics tried in order (compressed JPEG first, then raw)
    left_camera: [/left_camera/image_color/compressed, /left_camera/image_color]
    center_camera: [/center_camera/image_color/compressed, /center_camera/image_color]
    right_camera: [/right_camera/image_color/compressed, /right_camera/image_color]
  workers: 4                        # image-decoding threads (output is the same for any number; not a stage dependency)

timeline:                           # resampling onto a uniform clock (rules per channel: dbc/<vehicle>.yaml)
  rate_hz: 50.0                     # timeline rate (Hz)
  frame_tol_s: 0.025                # camera frame joins the nearest row within this (s)
  pose_stale_s: 0.5                 # GNSS pose older than this is null (s)
  udacity_pose_stale_s: 1.5         # the same for Udacity exports (GPS at 1 Hz)

windows:                            # sequences for the controllers, shaped [samples, timesteps, features]
  length: 50                        # time steps per window (1 s at 50 Hz)
  stride: 10                        # rows between window starts
  inputs: [speed_mps, steer_rad]    # model inputs (the paper: speed and steering angle)
  targets: [throttle, brake, torque]  # model outputs (throttle, brake in [0,1], torque in [-1,1])

camera_frames:                      # camera frames for the image models (stages camera_frames@, udacity_camera_frames@)
  width: 200                        # stored frame width (px)
  height: 66                        # stored frame height (px)
  shard_frames: 2048                # frames per .npy shard (a few large files, never one per frame)

train:                              # the models (stages train@, train_image@, baselines@, predict@)
  seed: 0                           # seeds init, shuffling, augmentation and dropout (same commit -> same weights)
  threads: 2                        # torch CPU threads (part of what makes CPU training bit-identical)
  device: auto                      # auto (CUDA when present, else CPU) | cpu | cuda
  workers: 1                        # controllers: data-parallel workers, each a share of every batch (1: one process)
  parallel: torch                   # workers > 1: torch (torchrun on this machine) | ray (Ray Train; engine.address)
  controller:                       # N2C and its kin: windows of (speed, steering angle) -> (throttle, brake, torque)
    nets: [lstm5, conv_lstm, conv]  # nets to train (pipeline.models registry), each with every loss
    losses: [mse, huber]            # mse | huber (smooth-L1)
    huber_delta: 1.0                # Huber's delta (the paper: 1.0)
    epochs: 8                       # maximum epochs (the paper: 500)
    patience: 4                     # stop after this many epochs without a better validation loss (null: never)
    batch_size: 32                  # windows per batch (the paper: 32)
    lr: 0.008                       # Adam learning rate (the paper: 0.008)
    decay: 0.0001                   # Keras time-based decay: lr / (1 + decay * iteration) (the paper: 0.0001)
    adam_eps: 1.0e-7                # Adam epsilon (Keras' default; PyTorch's is 1e-8)
    validation:                     # carved from the training drives by time blocks, never from test drives
      block_s: 20.0                 # block length (s) from each drive's start
      val_every: 5                  # every 5th block is validation (20 %)
      gap_windows: 1                # training windows within this many window lengths of validation are dropped
    augment:                        # training only; none may destroy or fake the derivative the pedals follow
      mirror: 0.5                   # probability a window is mirrored (steering angle and torque negated)
      time_warp: 0.0                # max strength of a smooth monotone time warp (0: off; the paper: 0.2).
                                    # Off: warping time rescales the apparent acceleration, the pedals stay
      noise_std: 0.02               # Gaussian noise on the standardised input levels (0: off)
      noise_smooth: 500             # its correlation: moving average over this many steps (1: white, the
                                    # paper's). 500: a slowly drifting sensor offset; white noise of 0.02
                                    # buries the ~0.0065 per-step change of standardised speed
    features:                       # causal differences the nets derive inside them (pipeline/models/features.py)
      lags: [5]                     # x_t - x_{t-5} of every input (0.1 s: acceleration, steering rate), scaled
                                    # to unit variance on the training windows; `features: null`: the paper's
                                    # plain inputs (speed, steering angle only)
    plain:                          # the ablation: these nets also train on the paper's plain inputs
      nets: [lstm5]                 # (no features) -> models/<dataset>/<net>-<loss>-plain.pt, their own row
      losses: [huber]
    reseed:                         # the headline net trained again with other seeds (stage train_seed@): the
      nets: [lstm5]                 # spread a retrain gives -> models/<dataset>/<net>-<loss>-seed<N>.pt, its own
      losses: [huber]               # row, the seeds' spread in the tables, its own closed-loop runs
      seeds: [1]                    # train.seed is seed 0 (train@'s model); these are the others
    by_dataset:                     # per-dataset overrides of the keys above (a mapping merged key by key)
      udacity: {lr: 0.001}          # at 0.008 over ~120 iterations Udacity's LSTM-5 collapsed to a constant
    net:                            # constructor overrides per net (empty: the defaults in pipeline/models)
      lstm5: {}                     # LSTM layers of 300, 250, 100, 50, 20 units
      conv_lstm: {}                 # 2 causal convolutions + 4 LSTM layers
      conv: {}                      # 5 causal convolutions
  tracking:                         # the tracking N2C (stage train_tracking@ over closed_loop.datasets; issue 22, 4c):
                                    # measured speed / steering history + desired speed / steering ahead -> throttle,
                                    # brake, torque; trained by hindsight (desired = what the human did next); drives
                                    # closed_loop@'s PP+TN and MPC+TN with no PID
    history_steps: 25               # measured history: the last 25 steps (0.5 s at 50 Hz) ...
    history_stride: 5               # ... every 5th (offsets -20, -15, -10, -5, 0)
    speed_horizon_steps: 50         # desired speed over the next 50 steps (1 s); closed loop: the virtual leader's
    speed_stride: 10                # ... every 10th (offsets 10, 20, 30, 40, 50)
    steer_horizon_steps: 4          # desired steering 4 steps (0.08 s) ahead; closed loop: the tracker's command, held.
                                    # Further ahead the net learns a weaker steering gain (at 10 m/s: 25 steps 0.8 N m/rad,
                                    # 10: 3.0, 4: 7.9; the simulated driver's arm: 6) and from 10 on a run left the lane
    steer_stride: 4                 # ... every 4th (one offset: a held command has one value)
    threads: 1                      # torch CPU threads for this net (train.threads: 2 took 73 s instead of ~8 s on a
                                    # loaded 2-core machine: a 64-wide MLP's steps only wait on the other thread)
    hidden: [64, 64]                # MLP hidden layer widths
    activation: relu                # relu | tanh
    epochs: 40                      # maximum epochs (~0.1 s each: 11,000 samples, one thread)
    patience: 8                     # stop after 8 epochs without a better validation loss
    batch_size: 256                 # samples per batch
    lr: 0.003                       # Adam learning rate
    decay: 0.0001                   # Keras time-based decay: lr / (1 + decay * iteration)
    adam_eps: 1.0e-7                # Adam epsilon
    validation:                     # time blocks of the training drives, as the controllers' (gap: a sample's span)
      block_s: 20.0                 # block length (s)
      val_every: 5                  # every 5th block is validation
    augment:                        # closed-loop robustness, training batches only (measured: both hurt, so off)
      history_noise_mps: 0.0        # white noise on the measured speed history, std (m/s); 0.05: speed error x2
      history_noise_rad: 0.0        # ... on the steering history, std (rad)
      hold_steer: 0.0               # share of samples whose desired steering is one value held over the steer
                                    # offsets (a no-op with one offset; with offsets 10..50 it left the lane)
      hold_steer_step: 4            # the offset whose value is held
  vision:                           # image -> (speed, steering angle) (stage train_image@)
    nets: [vision, pilotnet, vision2]  # the paper's CNN, NVIDIA's PilotNet, and the two-frame VisionNet (speed)
    targets: [speed_mps, steer_rad] # timeline columns predicted from each frame
    epochs: 12                      # maximum epochs (the paper: 300); early stopping below ends some runs sooner
    patience: 4                     # early stopping (epochs without a better validation loss)
    batch_size: 12                  # frames per batch (the paper: 12)
    lr: 0.003                       # Adam learning rate (the paper: 0.001, which in 8 smoke epochs left Udacity's
                                    # VisionNet at 0.67x the zero predictor's steering RMSE; 0.003: 0.42x)
    decay: 0.0001                   # Keras time-based decay (the paper: 0.0001)
    adam_eps: 1.0e-7                # Adam epsilon (Keras' default)
    frame_stride: 8                 # use every 8th camera frame (0.4 s apart; neighbouring frames are near copies)
    precise_bn:                     # recompute batch-norm statistics after each epoch (before validation)
      enabled: true                 # over unaugmented training frames, cumulative average (false: training's EMA)
      max_frames: 512               # evenly spaced training frames used
      batch_size: 64                # frames per batch
    validation:                     # time blocks of the training drives, as for the controllers
      block_s: 10.0                 # block length (s); 20 s left Udacity one block at near-constant speed
      val_every: 5                  # every 5th block is validation
      gap_s: 1.0                    # training frames within this of a validation frame are dropped (s)
    augment:                        # training only; label-true: nothing that moves the road's apparent heading
      brightness: 0.2               # brightness factor drawn from [1 - b, 1 + b]
      rotation_deg: 0.0             # rotation drawn from [-r, r] degrees (the paper: 20, which turns the road
                                    # by up to 20 deg without changing the steering label: off)
      shear: 0.0                    # shear drawn from [-s, s] rad (the paper: 0.15, the same objection: off)
      hflip: true                   # mirror half the frames, negating the steering angle (label-true)
    by_dataset:                     # per-dataset overrides of the keys above (a mapping merged key by key)
      udacity: {frame_stride: 4}    # one 120 s training drive: every 8th frame left ~240 to learn from
    by_net:                         # per-net overrides, merged after by_dataset (every net of `nets` listed)
      vision: {}
      pilotnet: {lr: 0.0015, epochs: 16, patience: 5}  # at 0.003 PilotNet collapsed to a constant (Udacity);
                                    # at 0.001 its speed stayed at 0.61x the mean predictor's (KIA validation)
      vision2: {}
    net:                            # constructor overrides per net
      vision: {input_hw: [33, 100], base_filters: 16, n_modules: 4, blocks_per_module: 1, pool_hw: [1, 6], dropout: 0.3}  # smoke: half-size input, 4 modules, a 1x6 grid (left to right) into the heads (the paper: global average pooling)
      pilotnet: {}                  # NVIDIA's layer sizes at 66 x 200
      vision2: {input_hw: [33, 100], base_filters: 16, n_modules: 4, blocks_per_module: 1, pool_hw: [1, 6], dropout: 0.3, frame_lag: 4}  # as vision, on frames t and t - 4 (0.2 s at 20 Hz): the speed is in the motion (lag 2 showed too little)

evaluate:                           # the paper's tables from the predictions (stages evaluate@, report)
  noise_sigmas: [0.0, 0.05, 0.1, 0.2, 0.5, 1.0]  # Gaussian input noise, std in standardised units (the paper: 1)
  noise_seed: 0                     # seeds the noise draws
  unified_controllers: [lstm5-huber, lstm5-mse]  # controllers behind the image models (Table VI)
  pairs:                            # the paper's tracker + controller pairs (PP+NN, PP+PID, MPC+NN, MPC+PID)
    datasets: [kia]                 # datasets with a GNSS pose on every row (Udacity's GPS is 1 Hz)
    trackers:
      pp: {k: 1.0, lfc_m: 4.0}      # pure pursuit look-ahead Ld = k v + lfc (s, m); shorter chases GNSS noise
      mpc: {horizon: 20, dt_s: 0.1, q_ey: 1.0, q_epsi: 2.0, r: 0.5, r_rate: 20.0}  # horizon steps, step (s), weights

closed_loop:                        # every pair drives the test route in the simulator (stage closed_loop@)
  datasets: [kia]                   # simulated datasets: their test drives' truth is the route and the reference
  dt_s: 0.02                        # control period (s); the simulator steps at 0.01 s
  seed: 0                           # seeds the (optional) actuator noise
  max_time_s: null                  # cap on each run's simulated time (null: 1.25 x the human's time to the end + 10 s)
  tune: {seed: 0, budget: 12}       # PID gains searched IN CLOSED LOOP on the training routes (candidates per tracker)
  noise_seeds: [1, 2, 3]            # the PID pairs again with actuator noise at the noise floor, per seed

report:                             # reports/metrics, reports/plots, reports/README.md (stage report)
  series: [lstm5-huber, pilotnet]   # models plotted recorded vs predicted (every output), for every dataset that
                                    # has them, one figure per test drive: reports/plots/figures/series_*.png

engine:                             # `n2c fleet repro`: who runs the per-drive stages that DVC finds stale
  kind: local                       # local (this machine) | ray (pip install -e '.[ray]')
  workers: null                     # processes at a time: `n2c fleet repro`'s drives and closed_loop@'s runs (null:
                                    # this machine's CPUs; ray without an address: the CPUs of a local cluster).
                                    # No stage declares it: it changes when work runs, never what it writes
  address: null                     # ray: an existing cluster (null: $RAY_ADDRESS, else one started for the run)
  stages: [decode, timeline, camera_frames, udacity_timeline, udacity_camera_frames]  # the per-drive stages

# GENERATED from `datasets` by n2c (dataset add / drive add / dataset sync): what dvc.yaml's foreach
# loops run over. Do not edit; every stage refuses to run when it is out of step with `datasets`.
dvc_foreach:
  datasets:
    kia: {vehicle: dbc/kia_soul_ev, raw: data/sim/kia}
    udacity: {vehicle: dbc/lincoln_mkz, raw: data/sim/udacity}
  can_drives:
    kia-train_01: {dataset: kia, drive: train_01, vehicle: dbc/kia_soul_ev, raw: data/sim/kia/train_01}
    kia-train_02: {dataset: kia, drive: train_02, vehicle: dbc/kia_soul_ev, raw: data/sim/kia/train_02}
    kia-test_01: {dataset: kia, drive: test_01, vehicle: dbc/kia_soul_ev, raw: data/sim/kia/test_01}
  udacity_drives:
    udacity-train_01: {dataset: udacity, drive: train_01, vehicle: dbc/lincoln_mkz, raw: data/sim/udacity/train_01}
    udacity-test_01: {dataset: udacity, drive: test_01, vehicle: dbc/lincoln_mkz, raw: data/sim/udacity/test_01}
  dataset_names: [kia, udacity]
  vision_datasets: [kia, udacity]
  closed_loop_datasets:
    kia: {vehicle: dbc/kia_soul_ev, raw: data/sim/kia}
