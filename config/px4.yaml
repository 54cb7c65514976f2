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
  gnss:
    receiver_delay_ms: 110.0   # fixes are fused at GPS_RAW_INT's time_usec minus this
                               # (EKF2_GPS_DELAY's default); a UNIX time_usec: at arrival, counted
navigator:
  # Off until the network's covariance is honest: in ArduCopter SITL, on a non-periodic box flight,
  # it engaged in a GPS cut with a mean horizontal NEES of 91 (the INS alone: 1.2). `outages` uses it.
  network_use: "off"
model:
  # Relative paths are read from this file's folder (the packaged copy: /usr/share/mqnav/models).
  path: ../models/quadrotor-compact.onnx
output:
  rate_hz: 30.0                # PX4 fuses external vision at 30-50 Hz
recording:
  tlog_dir: null               # the service records to /var/lib/mqnav (mqnavd.service's --tlog-dir)
