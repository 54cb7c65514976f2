# The soak's generated configuration (mqnav-sitl soak writes it to OUT/soak-mqnavd.yaml) plus what
# config/ardupilot.yaml and config/px4.yaml set for a multirotor's outages: the drag constraint
# (k 0.25 /s, sigma 2 m/s^2), the zero-velocity detector gated by the autopilot's ground state,
# and the learnt-error bound of the network (3 prior sigma). The shipped configs' other settings
# are for a flight controller's IMU and link and are left at the defaults here: the recorded
# flights' IMU is the datasets' Movella DOT (imu.vibration_factor 50, not the 10 of ArduCopter
# SITL's IMU) and the harness timestamps its fixes without a receiver lag.
# Used by scripts/results (block soak-shipped):
#   mqnav-sitl soak --s7 --hours 1 --daemon-config sitl/soak-shipped.yaml --out out/results/soak-shipped
input: {imu_source: RAW_IMU, baro_source: SCALED_PRESSURE}
autopilot: {ekf_source_switching: true}
model: {path: '../models/quadrotor-compact.onnx', imu_id: 1}
output: {odometry: false}
health: {interval_s: 1}
estimator:
  vehicle: multirotor
  constraints:
    use: outages
    zupt: {enabled: true, multirotor_needs_ground_state: true}
    drag: {k_per_s: 0.25, sigma_m_s2: 2.0}
navigator:
  network_use: outages
  network_error: {max_error_sigmas: 3.0}
