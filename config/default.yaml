# mqnavd configuration: the documented defaults, spelled out. Every key is optional; unknown keys
# are refused with their line. Check a file with `mqnavd --config FILE --check-config`.
# Relative paths (model.path, link.signing_key_file, recording.tlog_dir) are read from this file's
# folder, not the working directory.
# Frames and units: NED metres about the autopilot's EKF origin, body FRD, SI (src/frames.rs).
link:
  # Connection string as the MAVLink tools spell it: udpin:HOST:PORT (listen), udpout:HOST:PORT,
  # tcpin:HOST:PORT (one client), tcpout:HOST:PORT, serial:DEVICE:BAUD. Loopback by default: open
  # it to a network only where the autopilot really is on one.
  connection: udpin:127.0.0.1:14550
  accept_mavlink1: false     # we always send MAVLink 2
  signing_key_file: null     # 64 hex digits or a passphrase (SHA-256, as MAVProxy's `signing setup`)
  require_signed: true       # with a key: refuse and count unsigned frames
  signing_link_id: 0
  silence_timeout_s: 3.0     # nothing heard this long: link reported lost (TCP/serial re-opened)
  reconnect_delay_s: 1.0
autopilot:
  request_streams: true      # MAV_CMD_SET_MESSAGE_INTERVAL for the streams below, origin request
  imu_rate_hz: 120.0
  gnss_rate_hz: 5.0
  attitude_rate_hz: 10.0
  baro_rate_hz: 10.0         # the barometer message of input.baro_source (PX4: with HIGHRES_IMU)
  landed_state_rate_hz: 5.0  # EXTENDED_SYS_STATE: landed_state tells a multirotor's zero-velocity
                             #   detector it is on the ground (also: HEARTBEAT's armed flag)
  request_interval_s: 5.0    # re-ask while a stream runs below half its rate
  ekf_source_switching: false  # ArduPilot: MAV_CMD_SET_EKF_SOURCE_SET on outage / recovery
  gnss_source_set: 1
  external_nav_source_set: 2
  statustext: true           # "mqnav: GNSS lost: inertial dead reckoning" etc. on the GCS
  set_origin_after_s: 0.0    # >0: set the EKF origin to our first fix if the autopilot has none
  origin_hold_s: 1.0         # no pose until this long after the autopilot reports its origin
                             #   (GPS_GLOBAL_ORIGIN; also after a reboot, and after we set it)
  reassert_origin_after_reboot: false  # after a reboot, send the origin it had before at once
  own_origin_hold_s: 0.2     # ArduPilot: the hold when the origin reported is the one we told it
  gps_checks_after_boot_s: 12.0  # ArduPilot: GNSS source set no sooner after a boot's first fix
input:
  imu_source: RAW_IMU        # RAW_IMU | SCALED_IMU | SCALED_IMU2 | SCALED_IMU3 | HIGHRES_IMU
  imu_rate_hz: 120.0         # the networks' sample rate: the IMU is resampled to it
  max_imu_gap_s: 0.1         # longer gaps are not interpolated (counted, integrated as one step)
  sensor_to_body_deg: [0.0, 0.0, 0.0]  # roll, pitch, yaw of the IMU in the body frame
  autopilot_system_id: 0     # 0: the first autopilot heard
  default_h_acc_m: 3.0       # when GPS_RAW_INT reports neither h_acc nor eph
  default_v_acc_m: 5.0
  default_vel_acc_m_s: null  # speed accuracy where GPS_RAW_INT has no vel_acc (null: not fused)
  baro_source: SCALED_PRESSURE  # NONE | SCALED_PRESSURE | SCALED_PRESSURE2 | SCALED_PRESSURE3 | HIGHRES_IMU
estimator:                   # see config/estimator.yaml for the sensor model's keys
  max_step_sigmas: 5.0       # no update moves the position further than this many prior sigma_h
  gnss:
    gate_chi2: 16.27
    reset_after_s: 3.0
    recovery_s: 10.0         # after an outage: fixes within its covariance are taken at once
    fuse_velocity: true      # GPS_RAW_INT vel/cog with its accuracy
    velocity_sigma_added_m_s: 0.26  # added in quadrature to that accuracy (config/estimator.yaml)
    receiver_delay_ms: 0.0   # the receiver's lag before GPS_RAW_INT's time_usec (GPS_DELAY_MS)
  baro:
    enabled: true            # where the autopilot streams its barometer
  outage:                    # the covariance's inflation in an outage (config/estimator.yaml)
    consider_unobservable: true  # motion-only updates learn neither heading nor position
    heading_chord_floor: ground  # sigma_h at least the chord a heading error of sigma_psi turns the track through (off | ground | always)
    match_innovations_s: 10.0  # scaled by the last fixes' innovations where they were too large
    attitude_sigma_deg: 0.0    # and widened by what the aided filter could not see (0: none)
    accel_bias_sigma_m_s2: 0.0
    gyro_bias_sigma_deg_s: 0.0
    begin_after_s: 1.5         # no usable fix this long
navigator:
  network_use: outages       # off | outages | always (also between fixes: the paper's MQN/INS/GNSS)
  update_model: displacement # displacement (ours) | paper
  require_periodic: null     # network updates only while the motion is periodic (null: the
                             #   platform's: on, off on a ground vehicle, whose chord-frame network
                             #   was no worse on the windows the detector kept out; the learnt
                             #   agreement with GNSS still gates them. NavigatorConfig::
                             #   platform_requires_periodic has the car's figures)
  gnss_timeout_s: 2.5        # no good fix this long: dead reckoning
  max_h_acc_m: 15.0          # fixes worse than this are not fused
  heading_sigma_deg: 3.0     # ATTITUDE yaw as a heading measurement (0: unused)
  gap_accel_m_s2: 3.0        # motion assumed while the IMU is silent (reboot, link drop): the
  gap_rate_deg_s: 20.0       #   uncertainty added when coasting across the silence
  max_delay_s: 0.5           # fixes/headings this much older than the filter are fused at their
                             #   own time (a state history), older ones refused; 0: on arrival
  network:                   # the network's update (src/nav/aiding/network.rs)
    sigma_floor_m: 0.05      # lower bound on the network's 1-sigma per axis
    variance_scale: 1.0      # multiplies the network's variance
    gate_chi2: 0.0           # 3-dof chi-square gate (0: none)
    paper_sigma_h_m: 1.0     # the paper's update: fixed 1-sigma of its dead-reckoned position
    paper_sigma_v_m: 1.0
    correct_heading: true    # let the displacement correct the heading
    max_step_sigmas: 3.0     # a window moving the pose beyond this many sigma_h is down-weighted
    frame: null              # heading | chord: the frame of the network's labels (null: the
                             #   model's output.label_frame, else the platform's: ground chord;
                             #   one that contradicts the model's is refused at start-up)
    axis_variance_scale: null  # [fwd, lat, down] on the variance (null: ground [20, 1, 5] for a
                             #   model without output.variance_calibrated, else 1)
    lateral_sigma_floor_m: null  # (null: ground 0.2, else sigma_floor_m)
  network_error:             # the network's own error as filter states, and the gate learnt from
                             #   its agreement with GNSS (src/nav/aiding/network_error.rs)
    enabled: true            # with network_use: outages (the displacement update)
    scale_sigma: 0.1         # prior 1-sigma of the network's distance scale error
    offset_sigma_m_s: 0.2    # prior 1-sigma of its heading-frame velocity offset (fwd, right)
    scale_walk_per_sqrt_s: 0.002       # random-walk densities of both
    offset_walk_m_s_per_sqrt_s: 0.005
    learn_after_s: 0.0       # learnt from GNSS-aided windows after this long of GNSS aiding
    learn_ins_ratio: 0.25    #   and only where the aided INS's uncertainty of the window's
                             #   displacement (H P H^T) is at most this times the network's (0: all)
    agreement_windows: 30    # the agreement (NIS -> R inflation) over the last this many windows
    min_windows: 5           # once this many are measured, the network is trusted in an outage
    max_inflation: 10.0      #   only while the R inflation they call for is at most this
    max_error_sigmas: 0.0    #   and its learnt error within this many prior sigma (norm of
                             #   k/scale_sigma, u/offset_sigma); 0: unchecked. The autopilot
                             #   configs set 3 (a network far off on this vehicle, issue 13)
  periodicity:               # the gate on periodic motion (src/mqn/periodicity.rs)
    horizon_s: 8.0
    min_period_s: 0.8
    max_period_s: 4.0
    threshold: 0.3
    min_rate_rms: 0.05
    min_accel_rms: 0.3
  ood_gate:                  # the gate from the window's out-of-distribution score, where the
                             #   model has <model>.ood.json (src/mqn/ood.rs, `mqnav ood-stats`)
    enabled: true            # off: the periodicity detector alone, as before
    windows: 5               # score: mean Mahalanobis distance of the last 5 windows' statistics
    admit_below: 4.5         # at or below: admitted without the periodicity detector
    refuse_above: 4.5        # above admit_below and up to this: the detector decides
    far_variance_scale: 30.0 # above refuse_above: fused with 30x the network's variance (0: refused)
    far_needs_detector: true # ... and only where the periodicity detector fires too (a still or
                             #   straight-flying IMU scores as far as a climb)
model:
  path: null                 # e.g. /usr/share/mqnav/models/quadrotor-compact.onnx
  imu_id: null               # the model's per-IMU normaliser (null: pooled)
output:
  rate_hz: 30.0              # PX4 wants 30-50 Hz, ArduPilot at least 4 Hz
  vision_position_estimate: true
  odometry: false            # ODOMETRY (LOCAL_FRD / BODY_FRD) with body velocity as well
  min_position_sigma_m: 0.1
  min_angle_sigma_rad: 0.01
  max_horizontal_sigma_m: 50.0  # stop sending (STATUSTEXT says so) above this 1-sigma
recording:
  tlog_dir: null             # e.g. /var/lib/mqnav: mqnavd-<UNIX time>.tlog per run
health:
  interval_s: 10.0           # one-line health summary in the log
