# Signal map of the KIA Soul EV (2017, PS EV) drive-by-wire testbed with PolySync OSCC.
# Contract: docs/vehicle-map.md. Validate with `n2c vehicle check dbc/kia_soul_ev/vehicle.yaml`.
# Sign convention everywhere: ISO 8855 (x forward, y left, z up; positive angle/rate/torque = left).
name: kia_soul_ev
description: KIA Soul EV (2017) drive-by-wire testbed with PolySync OSCC (OBD-II bus can0, OSCC control bus can1)

buses:                                  # log interface name -> DBC (relative to this file)
  can0: kia_soul_ev.dbc                 # OBD-II bus (500 kbit/s) forwarded by the OSCC CAN gateway
  can1: kia_soul_ev.dbc                 # OSCC control bus: enable/disable/command/report frames, magic 0x05 0xCC

constants:
  # --- mass and geometry -------------------------------------------------------------------------
  mass_kg: 1565.0                       # 1,490 kg curb (Kia Soul EV 2015-17 spec sheet) + 75 kg driver (mass in running
                                        #   order, EU 1230/2012 / ISO 2416); OSCC hardware and computer not included
  wheelbase_m: 2.57                     # Kia Soul EV spec sheet: 2,570 mm
  track_front_m: 1.576                  # Kia Soul (PS) spec sheet, 16-inch wheels: 1,576 mm
  track_rear_m: 1.588                   # Kia Soul (PS) spec sheet, 16-inch wheels: 1,588 mm
  cg_to_front_axle_m: 1.23              # ASSUMPTION: 48 % of the wheelbase behind the front axle (front-motor EV with
                                        #   under-floor battery, near 52/48 front/rear weight split)
  cg_height_m: 0.55                     # ASSUMPTION: typical for a tall hatchback with an under-floor battery
  yaw_inertia_kgm2: 2580.0              # ASSUMPTION: Izz ~ m * a * b (dynamic index ~1, usual for passenger cars) with
                                        #   a = 1.23 m, b = 1.34 m
  # --- wheels and steering ------------------------------------------------------------------------
  tyre_radius_unloaded_m: 0.3262        # 205/60R16: (16 * 25.4 mm + 2 * 0.60 * 205 mm) / 2 = 326.2 mm
  wheel_radius_m: 0.317                 # effective rolling radius ~ 0.97 x unloaded radius (usual loaded-tyre factor)
  steering_ratio: 13.7                  # steering wheel angle / road wheel angle; 13.7 as used by openpilot forks for the
                                        #   Kia Soul EV (SK3, "average of the platforms"); PS-generation value ASSUMED equal
  max_steering_wheel_angle_rad: 8.3776  # ASSUMPTION 480 deg each way (~2.7 turns lock-to-lock), derived: 10.6 m turning
                                        #   circle (spec sheet) -> outer/inner road wheel ~29/36 deg at lock, mean ~32.5 deg
                                        #   x 13.7 = 445 deg, rounded up for the ratio's rise towards lock
  max_road_wheel_angle_rad: 0.6115      # max_steering_wheel_angle_rad / steering_ratio (35 deg)
  max_steering_wheel_rate_radps: 8.7266 # 500 deg/s: ASSUMPTION, fast human hand-over-hand rate (SAS_Speed saturates at 1020)
  steering_delay_s: 0.1                 # ASSUMPTION: first-order steering lag used by MPC/sim (Autoware mpc_follower default)
  # --- powertrain ---------------------------------------------------------------------------------
  motor_peak_power_w: 81400.0           # Kia Soul EV spec sheet: 81.4 kW permanent-magnet synchronous motor
  motor_peak_torque_nm: 285.0           # Kia Soul EV spec sheet: 285 N.m
  final_drive_ratio: 8.206              # Kia Soul EV single-speed reduction gear 8.206:1 (spec sheet)
  max_speed_mps: 40.28                  # 145 km/h electronically limited top speed (spec sheet)
  max_regen_decel_mps2: 1.5             # ASSUMPTION: lift-off regeneration in the strongest B-mode ~0.15 g
  # --- resistances --------------------------------------------------------------------------------
  drag_coefficient: 0.35                # Kia press release for the Soul EV: Cd 0.35
  frontal_area_m2: 2.45                 # ASSUMPTION: 0.85 x width 1.80 m x height 1.60 m (usual fill factor)
  rolling_resistance: 0.010             # ASSUMPTION: low-rolling-resistance 205/60R16 EV tyres, 0.008-0.011 typical
  air_density_kgpm3: 1.204              # ISA air at 20 C, sea level
  # --- brakes -------------------------------------------------------------------------------------
  brake_decel_per_pa: 1.05e-06          # ASSUMPTION: deceleration per master-cylinder pressure, 0.105 m/s^2 per bar,
                                        #   i.e. 1 g at ~93 bar (typical C-segment hydraulic brake gain)
  max_brake_decel_mps2: 9.5             # ASSUMPTION: tyre-road limit on dry asphalt (~0.97 g) with ABS

channels:
  wheel_speed_fl:
    signal: WHEEL_SPEEDS.WHEEL_SPEED_FL
    bus: can0
    unit: km/h
    si_unit: m/s
    scale: 0.2777777777777778           # 1 / 3.6
    offset: 0.0
    range: [0.0, 45.0]                  # 162 km/h > 145 km/h top speed
    resample: linear
    stale_s: 0.1                        # 50 Hz frame; OSCC warns after 50 ms, we null after 5 periods
    required: true
    normalise: none
  wheel_speed_fr:
    signal: WHEEL_SPEEDS.WHEEL_SPEED_FR
    bus: can0
    unit: km/h
    si_unit: m/s
    scale: 0.2777777777777778
    offset: 0.0
    range: [0.0, 45.0]
    resample: linear
    stale_s: 0.1
    required: true
    normalise: none
  wheel_speed_rl:
    signal: WHEEL_SPEEDS.WHEEL_SPEED_RL
    bus: can0
    unit: km/h
    si_unit: m/s
    scale: 0.2777777777777778
    offset: 0.0
    range: [0.0, 45.0]
    resample: linear
    stale_s: 0.1
    required: true
    normalise: none
  wheel_speed_rr:
    signal: WHEEL_SPEEDS.WHEEL_SPEED_RR
    bus: can0
    unit: km/h
    si_unit: m/s
    scale: 0.2777777777777778
    offset: 0.0
    range: [0.0, 45.0]
    resample: linear
    stale_s: 0.1
    required: true
    normalise: none
  steering_wheel_angle:
    signal: SAS11.SAS_Angle             # wire value is already ISO (positive = left): scale is +pi/180, NOT negated.
    bus: can0                           #   (OSCC's API get_steering_wheel_angle() negates it; we decode the wire.)
    unit: deg
    si_unit: rad
    scale: 0.017453292519943295         # pi / 180
    offset: 0.0
    range: [-8.3776, 8.3776]            # +-480 deg = max_steering_wheel_angle_rad
    resample: linear
    stale_s: 0.1                        # 100 Hz frame
    required: true
    normalise: symmetric
  throttle:
    signal: E_EMS11.Accel_Pedal_Pos
    bus: can0
    unit: count                         # raw 0..254 (the DBC has no unit for this field)
    si_unit: "1"
    scale: 0.003937007874015748         # 1 / 254 (openpilot: gas = Accel_Pedal_Pos / 254)
    offset: 0.0
    range: [0.0, 1.0]
    resample: linear
    stale_s: 0.1
    required: true
    normalise: unit
  brake:
    signal: ESP12.CYL_PRES
    bus: can0
    unit: bar
    si_unit: Pa
    scale: 100000.0                     # 1 bar = 1e5 Pa
    offset: 0.0
    range: [0.0, 1.5e+07]               # 0..150 bar: panic stops reach 100-150 bar master-cylinder pressure (ABS
                                        #   saturates ~100-120 bar), the field tops out at 409.5 bar (ESC pump only);
                                        #   150 bar keeps hard stops below 1.0 without squashing normal 5-30 bar braking
    resample: linear
    stale_s: 0.1
    required: true
    normalise: unit
  steering_torque:
    signal: MDPS12.CR_Mdps_StrColTq     # driver column torque, positive = left (openpilot steeringTorque sign)
    bus: can0
    unit: N.m
    si_unit: N.m
    scale: 1.0
    offset: 0.0
    range: [-8.0, 8.0]                  # the 11-bit sensor field's span (+-8 N.m); humans rarely exceed +-5 N.m
    resample: linear
    stale_s: 0.1
    required: true
    normalise: symmetric
  yaw_rate:
    signal: ESP12.YAW_RATE
    bus: can0
    unit: deg/s
    si_unit: rad/s
    scale: 0.017453292519943295
    offset: 0.0
    range: [-0.7147, 0.7147]            # +-40.95 deg/s, the field's span
    resample: linear
    stale_s: 0.1
    required: false
    normalise: symmetric
  accel_lon:
    signal: ESP12.LONG_ACCEL
    bus: can0
    unit: m/s^2
    si_unit: m/s^2
    scale: 1.0
    offset: 0.0
    range: [-10.23, 10.23]
    resample: linear
    stale_s: 0.1
    required: false
    normalise: symmetric
  accel_lat:
    signal: ESP12.LAT_ACCEL
    bus: can0
    unit: m/s^2
    si_unit: m/s^2
    scale: 1.0
    offset: 0.0
    range: [-10.23, 10.23]
    resample: linear
    stale_s: 0.1
    required: false
    normalise: symmetric
  # steering_rate is not mapped: SAS11.SAS_Speed is an unsigned magnitude; derive the signed rate from the angle.
