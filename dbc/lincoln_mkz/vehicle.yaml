# Signal map of Udacity's Lincoln MKZ (Dataspeed drive-by-wire kit, dbw_mkz ROS driver) as its data are
# published: the CSV export of rwightman/udacity-driving-reader (bagdump.py). Format: pipeline/udacity/bagdump.py.
# There is no DBC (`source: udacity_csv`): every `signal` is `<csv file stem>.<column>` of the export
# (steering.angle = column `angle` of steering.csv), read by pipeline.udacity.bagdump (not by the CAN decoder);
# `n2c vehicle check` checks each against the columns and units the importer knows
# (pipeline.udacity.bagdump.UDACITY_SIGNAL_UNITS). The export has no wheel speeds: `vehicle_speed` replaces them.
# Sign convention: ROS REP 103 = ISO 8855 (x forward, y left; positive steering angle/torque = left).
name: lincoln_mkz
description: Udacity self-driving car (Lincoln MKZ, Dataspeed DBW), udacity-driving-reader CSV export

source: udacity_csv

constants:
  # --- mass and geometry -------------------------------------------------------------------------
  mass_kg: 1811.35                      # 1,736.35 kg: Udacity CarND-Capstone dbw_node `vehicle_mass` for its MKZ
                                        #   ("Carla") + 75 kg driver (mass in running order, as for the KIA)
  wheelbase_m: 2.8498                   # CarND-Capstone dbw_node `wheel_base` 2.8498 m (Lincoln MKZ spec: 112.2 in)
  track_front_m: 1.588                  # ASSUMPTION: ~62.5 in, CD4-platform (MKZ/Fusion) front track
  track_rear_m: 1.580                   # ASSUMPTION: ~62.2 in rear track
  cg_to_front_axle_m: 1.225             # ASSUMPTION: 43 % of the wheelbase (57/43 front/rear, FWD sedan with the
                                        #   hybrid battery behind the rear seat)
  cg_height_m: 0.55                     # ASSUMPTION: typical mid-size sedan
  # --- wheels and steering ------------------------------------------------------------------------
  tyre_radius_unloaded_m: 0.3284        # ASSUMPTION 225/50R17 (base MKZ): (17 * 25.4 + 2 * 0.50 * 225) / 2 mm
  wheel_radius_m: 0.3186                # effective rolling radius ~0.97 x unloaded radius
  steering_ratio: 14.8                  # dbw_mkz_can `steering_ratio` default and CarND-Capstone `steer_ratio`: 14.8
  max_steering_wheel_angle_rad: 8.2030  # 470 deg: dbw_mkz_can clamps SteeringCmd to +-4700 x 0.1 deg
                                        #   (CarND-Capstone uses max_steer_angle 8 rad); lock 8.203/14.8 = 31.8 deg
  max_steering_wheel_rate_radps: 8.7266 # ASSUMPTION: 500 deg/s, fast human hand-over-hand rate
  steering_delay_s: 0.1                 # ASSUMPTION: first-order steering lag for MPC/sim (Autoware mpc_follower)
  cornering_stiffness_front_npr: 100000.0  # ASSUMPTION: 2 x 50 kN/rad (KIA model's values scaled with axle load)
  cornering_stiffness_rear_npr: 130000.0   # ASSUMPTION: 2 x 65 kN/rad; understeer gradient ~2.4 deg/g
  # --- powertrain (the simulator's single-ratio electric drive standing in for the hybrid eCVT) -----
  motor_peak_power_w: 141000.0          # Lincoln MKZ Hybrid system power 188 hp (141 kW), manufacturer figure
  motor_peak_torque_nm: 240.0           # ASSUMPTION: traction motor of Ford's HF35 hybrid transaxle, ~177 lb-ft
  final_drive_ratio: 8.0                # ASSUMPTION: overall motor-to-wheel ratio giving ~3 m/s^2 launch
                                        #   (240 x 8 x 0.97 / 0.3186 m / 1,811 kg), 0-100 km/h ~8.5 s
  max_speed_mps: 51.4                   # ASSUMPTION: 185 km/h electronically limited
  max_regen_decel_mps2: 1.0             # ASSUMPTION: hybrid lift-off regeneration ~0.1 g (informational)
  # --- resistances --------------------------------------------------------------------------------
  drag_coefficient: 0.30                # ASSUMPTION: typical for a 2013-2016 mid-size sedan
  frontal_area_m2: 2.34                 # ASSUMPTION: 0.85 x width 1.864 m x height 1.476 m
  rolling_resistance: 0.010             # ASSUMPTION: all-season touring tyres, 0.008-0.012 typical
  air_density_kgpm3: 1.204              # ISA air at 20 C, sea level
  # --- brakes -------------------------------------------------------------------------------------
  brake_decel_per_pa: 9.80665e-07       # ASSUMPTION: 1 g at 100 bar master-cylinder pressure; the simulator's
                                        #   pressure maps to brake_input 0.15..0.50 as 0..100 bar (pipeline/sim/
                                        #   udacity_export.py BRAKE_FULL_PEDAL_PA)
  max_brake_decel_mps2: 9.0             # ASSUMPTION: tyre-road limit on dry asphalt with ABS

channels:
  vehicle_speed:                        # no wheel speeds in the export: features puts this into speed_mps
    signal: steering.speed              # SteeringReport.speed: dbw_mkz_can SPEED x 0.01 km/h, float32, m/s
    unit: m/s
    si_unit: m/s
    scale: 1.0
    offset: 0.0
    range: [0.0, 60.0]
    resample: linear
    stale_s: 0.1                        # 50 Hz report; null after 5 periods
    required: true
    normalise: none
  steering_wheel_angle:
    signal: steering.angle              # SteeringReport.steering_wheel_angle: 0.1 deg steps, rad, + = left (REP 103)
    unit: rad
    si_unit: rad
    scale: 1.0
    offset: 0.0
    range: [-8.2030, 8.2030]            # +-470 deg = max_steering_wheel_angle_rad
    resample: linear
    stale_s: 0.1
    required: true
    normalise: symmetric
  steering_torque:
    signal: steering.torque             # SteeringReport.steering_wheel_torque: driver torque, 0.0625 N.m steps, + = left
    unit: N.m
    si_unit: N.m
    scale: 1.0
    offset: 0.0
    range: [-8.0, 8.0]                  # the int8 x 0.0625 N.m field spans -8.0..7.94 N.m
    resample: linear
    stale_s: 0.1
    required: true
    normalise: symmetric
  throttle:
    signal: throttle.throttle_input     # ThrottleReport.pedal_input: pedal sensor, unitless, 0.15 (released) to 0.80
    unit: "1"                           #   (dbw_mkz_msgs ThrottleReport.msg: "Unitless, range 0.15 to 0.80")
    si_unit: "1"
    scale: 1.0
    offset: 0.0
    range: [0.15, 0.80]                 # normalise unit: timeline throttle = (input - 0.15) / 0.65
    resample: linear
    stale_s: 0.1
    required: false                     # older exports (e.g. the Challenge 2 release) have no throttle.csv
    normalise: unit
  brake:
    signal: brake.brake_input           # BrakeReport.pedal_input: pedal sensor, unitless, 0.15 (released) to 0.50
    unit: "1"                           #   (dbw_mkz_msgs BrakeCmd.msg CMD_PEDAL: "Unitless, range 0.15 to 0.50");
    si_unit: "1"                        #   a pedal position (brake si_unit 1 + normalise unit), not a pressure
    scale: 1.0
    offset: 0.0
    range: [0.15, 0.50]                 # normalise unit: timeline brake = (input - 0.15) / 0.35
    resample: linear
    stale_s: 0.1
    required: false                     # older exports have no brake.csv
    normalise: unit
  # Not mapped: imu.csv ax/ay (the axis convention of /vehicle/imu/data_raw changed between dbw_mkz versions:
  # early drivers wrote x = lateral, y = longitudinal; later REP 103 x = forward, y = left), gear.csv.
