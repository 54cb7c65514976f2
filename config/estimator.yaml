# Estimator configuration: the documented defaults, spelled out. Every key is optional.
# Units are the datasheet's; mqnav converts to SI once (src/nav/config.rs).
imu:
  # Movella DOT datasheet values (the sensor of both bundled datasets).
  gyro_arw_deg_per_sqrt_h: 0.42        # 0.007 deg/s/sqrt(Hz)
  accel_vrw_m_s_per_sqrt_h: 0.071      # 120 ug/sqrt(Hz)
  gyro_bias_instability_deg_per_h: 10.0
  accel_bias_instability_mg: 0.03
  bias_correlation_time_s: 100.0
  # White noise seen on the airframe relative to the datasheet (propellers, motors). Calibrated
  # on the quadrotor's training sessions: the DOT's specific force disagrees with the reference
  # by 0.61 m/s per second RMS (`cargo run --example imu_vs_reference`), and at 10 the filter
  # refused most S7 receiver velocities and entered outages overconfident. S7 (5 draws), training
  # sessions 12.25/12.49 (H 3, 5-10), INS alone / INS + network, HRMSE and NEES_h: 10 181 m 8.9 /
  # 79 m 7.9; 50 121 m 2.9 / 43 m 2.1; 150 81 m 1.0 / 46 m 0.9. Validation session 13.52
  # (H 22-26): 10 72 m 3.2 / 6.3 m 1.9 (with the floors below at 2 deg, 0.5, 0.2); 50 48 m 2.7 /
  # 5.7 m 1.4 (no floors). S1 4.61 -> 4.63 m, S5 ours 2.14 -> 2.15 m there.
  # A flight controller on an airframe is another sensor: config/ardupilot.yaml sets its own.
  vibration_factor: 50.0
  # A ground vehicle's (vehicle: ground, or a model whose platform is one; null: the above). The
  # same DOT on the RC car: S1 on its training missions h, j-n (3 draws) 10 3.19 m, 20 3.29 m,
  # 50 3.62 m; S7 INS alone NEES_h 10 1.16, 20 0.46, 50 0.26 (outage_nees_diag, 1 draw).
  ground_vibration_factor: 10.0
  # Turn-on biases: the initial bias uncertainty (1 sigma).
  gyro_turn_on_bias_deg_s: 1.0
  accel_turn_on_bias_m_s2: 0.5
initial:
  position_m: 0.5
  velocity_m_s: 0.3
  tilt_deg: 3.0        # covers the IMU's mounting misalignment
  heading_deg: 5.0
# No update may move the horizontal position by more than this many prior sigma_h (the replay
# harness's unjustified-jump factor); 0 disables it. The network has its own rule
# (navigator.network.max_step_sigmas in the daemon's file).
max_step_sigmas: 5.0
# Inflation (never below 1) in an outage (no usable fix for begin_after_s after GNSS was fused),
# so that the covariance covers the real error; S1-S5 never have such a gap. Why and what it
# measured: src/nav/config.rs (OutageInflation). The values are the DOT's on a quadrotor.
outage:
  network_variance_scale: 1.0  # times navigator.network.variance_scale (network_use: outages)
  process_noise_scale: 1.0     # times the IMU's noise densities (Q by its square)
  attitude_sigma_deg: 0.0      # 1-sigma added to each attitude axis as the outage begins
  accel_bias_sigma_m_s2: 0.0   # 1-sigma added to each accelerometer bias axis as it begins
  gyro_bias_sigma_deg_s: 0.0   # 1-sigma added to each gyroscope bias axis as it begins
                               # (0: with the calibrated vibration_factor they are not needed)
  consider_unobservable: true  # updates of the motion alone neither learn the heading nor shrink
                               #   the horizontal position (an AHRS heading still corrects it)
  heading_chord_floor: ground  # off | ground | always: the horizontal position covariance at least
                               #   the chord's second moment a heading error of the filter's sigma_psi
                               #   turns the track since the loss through (src/nav/heading_chord.rs),
                               #   with the network's displacement or a ground vehicle's no-slip constraint
  match_innovations_s: 10.0    # covariance matching on the fixes of this many s before the loss (0: off)
  begin_after_s: 1.5           # no usable fix this long: the outage begins (capped by navigator.gnss_timeout_s)
gnss:
  gate_chi2: 16.27     # 3-dof chi-square, 99.9 %; 0 disables the gate
  reset_after_s: 3.0   # re-anchor on the fixes after they were rejected this long
  recovery_s: 10.0     # after an outage: a refused fix within the outage's covariance re-anchors
  fuse_velocity: true  # the receiver's velocity, where it reports one
  velocity_gate_chi2: 16.27     # 3-dof chi-square gate on the velocity (0: none)
  velocity_gate_chi2_2d: 13.82  # 2-dof, for a receiver without vertical velocity
  # Added in quadrature to the receiver's velocity accuracy (m/s, each axis): the velocity's error
  # against the motion the IMU senses that the receiver's own accuracy leaves out (timing, lever
  # arm, the receiver's filtering; on the datasets the reference's velocity the S7 receiver is
  # drawn from). Measured on the quadrotor's training sessions (`cargo run --example
  # imu_vs_reference`): the 1-s disagreement of the IMU with the reference is anticorrelated from
  # one second to the next, an error on the velocity of 0.26 m/s, not an IMU random walk. Without
  # it the aided INS's 1-s displacement error was 3x its sigma and 14 % of the S7 velocities were
  # refused (`cargo run --example window_displacement_diag`); src/nav/aiding/gnss.rs has the figures.
  velocity_sigma_added_m_s: 0.26
  # The GNSS antenna from the IMU, body FRD (forward, right, down), m: ArduPilot's GPS_POS1_X/Y/Z,
  # PX4's EKF2_GPS_POS_X/Y/Z. The fixes are the antenna's: p + C r and v + C (w x r) (Groves
  # 14.3). 0 (the receiver at the IMU) by default. The quadrotor's S7 receiver (the reference
  # point) sits ~0.25 m above the DOTs, [0, 0, -0.25] (the labeller's lever arm): on the training
  # Horizontal paths it takes the refused S7 velocities 2.1 -> 0 % and INS + network 87 -> 93 %
  # under 10 m for 30 s (src/nav/aiding/gnss.rs, `lever_arm_m`); not yet the default.
  lever_arm_m: [0.0, 0.0, 0.0]
  simulation:          # PROTOCOL.md's receiver model, used by `mqnav eval`
    rate_hz: 1.0
    sigma_h_m: 3.0
    sigma_v_m: 5.0
baro:                  # barometric altitude with a bias state (src/nav/aiding/baro.rs)
  enabled: true
  sigma_m: 0.5         # 1-sigma of one reading
  bias_walk_m_per_sqrt_s: 0.05  # bias random walk (weather, the sensor warming up)
  bias_sigma_m: 1.0    # extra 1-sigma of the bias when set from a reading
  gate_chi2: 10.83     # 1-dof chi-square, 99.9 %; 0 disables the gate
  reset_after_s: 5.0   # re-anchor the bias (not the position) after rejections this long
  frozen_after_s: 2.0  # the same reading this long: a frozen sensor, refused
# The platform class: multirotor or ground. Unset, the model's metadata (its `platform`)
# decides; a model whose platform contradicts it is refused at start-up.
# vehicle: ground
constraints:           # motion constraints (src/nav/aiding/constraints.rs), off by default
  use: off             # off | network-weak | outages | always
  rate_hz: 10.0
  weak_sigma_m: 1.0    # a network update less sure than this counts as weak
  mounting_rpy_deg: [0.0, 0.0, 0.0]   # IMU attitude in the vehicle frame
  nhc:                 # ground: no lateral/vertical velocity
    enabled: true
    sigma_lateral_m_s: 0.2
    sigma_vertical_m_s: 0.1
    while_aided: true  # also while GNSS aids: the receiver's velocity then aligns the heading
    lever_arm_m: [0.2, 0.0, 0.0]  # IMU from the rear axle (vehicle FRD): the car's, from examples/car_nhc_lever
  forward_speed:       # ground: the network's distance per window
    enabled: true
    extra_sigma_m_s: 0.1
    min_unsigned_speed_m_s: 0.3
  drag:                # multirotor: f_xy = -k v_xy
    enabled: true
    k_per_s: 0.25
    quadratic_per_m: 0.0 # f_xy = -(k + quadratic_per_m |v_xy|) v_xy where the drag is not linear
    sigma_m_s2: 1.0
    # The relation's offset (the IMU's tilt against the thrust axis times g, a steady wind
    # times k; the bundled quadrotor's DOTs: about (-1.7, +0.6) m/s², 10 deg nose-down), learnt
    # while GNSS aids (src/nav/aiding/drag.rs, DragOffset), from this prior:
    offset_m_s2: [0.0, 0.0]
    offset_sigma_m_s2: 2.0
    learn_offset: true
    offset_memory_s: 60.0       # learnt over about the latest minute of aided flight
    offset_correlation_s: 60.0  # in an outage its error counts as constant this long
    # The offset changes with the wind in the body (a wind shift, a turn) and the trim: where
    # the last 5 s of aided residuals differ from the 60-s mean beyond 4 sigma of their own
    # scatter, it is learnt afresh (0: never; their scatter then inflates nothing either).
    offset_check_s: 5.0
    network_weak_only: true     # only where the network gives no confident update
  zupt:                # at rest: zero velocity
    enabled: true
    window_s: 0.5
    max_accel_std_m_s2: 0.1
    max_gyro_std_deg_s: 1.0
    sigma_m_s: 0.05
    # A multirotor: only where its autopilot says it is on the ground (EXTENDED_SYS_STATE
    # ON_GROUND, or disarmed without a landed state; the daemon's input), the IMU agreeing: an
    # unaccelerated flight looks as quiet. Offline eval has no autopilot: no ZUPT for it there.
    multirotor_needs_ground_state: true
    ground_state_timeout_s: 3.0  # the autopilot's word not renewed this long: unknown (airborne)
