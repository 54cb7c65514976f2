# mqnavd beside PX4 (v1.14+, EKF2). Check: mqnavd --config FILE --check-config
#
# PX4 parameters to set:
#   MAV_1_CONFIG     = TELEM 2, MAV_1_MODE = Onboard, SER_TEL2_BAUD = 921600
#   EKF2_EV_CTRL     = 1      bit 0: horizontal position (add 2 for vertical position)
#   EKF2_EV_DELAY    = 0      our poses carry the IMU's own timestamp (mapped through TIMESYNC)
#   EKF2_EV_NOISE_MD = 0      use the message's variances, EKF2_EVP_NOISE (0.1 m) as a floor
#   EKF2_EVP_GATE    = 5
#   EKF2_GPS_CTRL    = 7      keep GNSS; PX4 fuses the external position as relative aiding
#                            while GNSS is good and as the reference once GNSS drops
#   EKF2_HGT_REF     = 0      barometric height
link:
  connection: serial:/dev/ttyAMA0:921600
autopilot:
  ekf_source_switching: false  # ArduPilot only
input:
  imu_source: HIGHRES_IMU      # SI floats
  baro_source: HIGHRES_IMU     # abs_pressure where fields_updated marks it
estimator:
  # A copter (Rover, boat: ground). Its rotor drag, f_xy = -k v_xy, bounds the INS's velocity
  # in GNSS outages. ArduCopter SITL (PX4 not flown), a 60-s GPS cut of a 50-m box at 4.5 m/s,
  # network off, ArduPilot's error at +10/+30/+60 s: without it 3.3-3.5 / 10.7-11.9 / 51-54 m
  # and an EKF failsafe at +58 s; with k fitted (0.45, sigma 1) 3.0-3.5 / 4.7-5.6 / 3.8-5.9 m,
  # mean NEES 1.5-1.8 in the cut; with k 45 % low (0.25) and sigma 2 (below) 4.0 / 20 / 18 m,
  # NEES 2.3 (that k at sigma 1: NEES 6.5). Fit k on a flight of yours with a velocity
  # reference (README: `fit_drag` reads the bundled quadrotor dataset's format; in SITL
  # `mqnav-sitl copter` prints it), then set sigma_m_s2 to 1.0.
  vehicle: multirotor
  constraints:
    use: outages
    # The zero-velocity detector only on the ground: where the autopilot says so (EXTENDED_SYS_STATE
    # ON_GROUND, or HEARTBEAT disarmed without a landed state) and the IMU is still. In the air
    # it called a window "at rest" when |f| and the rates hardly vary, which an unaccelerated
    # multirotor shows at any constant speed (the drag already says v = 0 where f_xy = 0).
    # ArduCopter SITL (no vibration), a 100-m out-and-back line, a 60-s cut, network off: the
    # IMU alone deciding, 13 s of the cut "at rest" and three false zero velocities fused,
    # ArduPilot 26.6-31.5 m off at +30 s, NEES 15-22; without it 6.4 m, NEES 1.25. On the pad,
    # disarmed, a 20-s GPS cut: without it mqnavd's 1-sigma passed 50 m in 10 s (poses withheld,
    # ArduPilot 3.65 m off); with it 0.01 m, sigma held at 3.3 m. Rotors spinning on the ground
    # vibrate: the detector stays quiet there (no aid, the safe side).
    zupt:
      enabled: true
      multirotor_needs_ground_state: true
    # The drag on every trajectory type of the bundled quadrotor (these settings; mqnav eval
    # S7, training sessions, 5 draws, INS + network -> + drag, horizontal RMSE): Vertical
    # (periodic climbs and descents, 30 paths) 19.6 -> 11.5 m, StraightLine 2.50 -> 2.50 m,
    # Horizontal 8.42 -> 8.49 m, NEES 1.2-1.5 either way; replayed through mqnavd (mqnav-sitl
    # fly --no-offline, 56 paths, generated config -> sitl/soak-shipped.yaml) outage RMSE
    # 14.2 -> 12.7 m, worst 89.5 -> 61.7 m, NEES 0.88 -> 0.75. The relation holds in vertical
    # flight (k 0.25 at 0-12 m/s); its offset (k times the wind in the body) changes with a wind
    # shift or a turn: the offset's change check (drag.offset_check_s) learns it afresh, and a
    # change too young for the check widens its variance. The 1-h soak with these settings
    # (mqnav-sitl soak --daemon-config sitl/soak-shipped.yaml [--s7]): worst error within 10 s
    # after an outage 8.1 m (S7 sensors: 8.1 m; 40.8 / 48.4 m before the two, from
    # Vertical/path_16 flown after path_15).
    drag:
      k_per_s: 0.25            # fitted on the bundled quadrotor's flights
      sigma_m_s2: 2.0          # 1-sigma of the relation per 0.1 s, for an airframe not fitted
  imu:
    # The default (50) is calibrated for the datasets' Movella DOT strapped to a quadrotor; a
    # flight controller's IMU in ArduCopter SITL was honest at 10 (60-s cut: ArduPilot 3.2 / 5.0 /
    # 5.8 m off at +10/+30/+60 s, mqnavd's NEES 1.6). Measure yours on a recorded flight.
    vibration_factor: 10.0
  gnss:
    receiver_delay_ms: 110.0   # fixes are fused at GPS_RAW_INT's time_usec minus this
                               # (EKF2_GPS_DELAY's default); a UNIX time_usec: at arrival, counted
    lever_arm_m: [0.0, 0.0, 0.0]   # the antenna from the IMU, body FRD, m: your EKF2_GPS_POS_X/Y/Z
navigator:
  # The shipped network (model.path) is used in GNSS outages only, and only behind its gates:
  # how far the window's IMU statistics lie from the network's training windows (ood_gate, with
  # the model's .ood.json: near ones are admitted, far ones fused at 30x the network's variance
  # where the periodic-motion detector fires too (a vehicle at rest scores as far as a climb);
  # without the file, periodic motion: require_periodic), its agreement with GNSS while aided, and the
  # error it learnt against GNSS on this vehicle (below). "off" turns it off (the INS, barometer
  # and drag constraint still carry an outage); `model: {path: null}` does not load it at all.
  network_use: outages
  # The network's learnt error (scale, offset) must stay within 3 prior sigma for it to be
  # trusted in an outage: beside ArduCopter SITL the shipped quadrotor network needed 33 % and
  # 0.6 m/s (5 sigma) on a box flight, and made the cut worse (7.3-7.6 m at +30 s); kept out by
  # this bound, the cut is as with the network off (sitl/tests/ardupilot.rs).
  network_error:
    max_error_sigmas: 3.0
model:
  # Relative paths are read from this file's folder (the packaged copy: /usr/share/mqnav/models).
  path: ../models/quadrotor-compact.onnx
output:
  rate_hz: 30.0                # PX4 fuses external vision at 30-50 Hz
recording:
  tlog_dir: null               # the service records to /var/lib/mqnav (mqnavd.service's --tlog-dir)
