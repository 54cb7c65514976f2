"""pymavlink, an independent MAVLink implementation, plays the autopilot against a running mqnavd.

It sends what ArduPilot sends (HEARTBEAT, GPS_GLOBAL_ORIGIN, RAW_IMU in milli-g / milli-rad/s,
ATTITUDE, GPS_RAW_INT with h_acc/v_acc) and checks that it decodes what the daemon sends back:
HEARTBEAT from an onboard controller at component 197, the stream requests, TIMESYNC answers,
VISION_POSITION_ESTIMATE with its covariance[21] and reset_counter extensions, and the
STATUSTEXT of a GNSS loss. Exits non-zero on the first failed check.

    python tests/pymavlink/peer.py --daemon target/debug/mqnavd
"""

import argparse
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time

os.environ["MAVLINK20"] = "1"  # pymavlink reads it at import: MAVLink 2 with extensions
from pymavlink import mavutil  # noqa: E402

LAT, LON = 32.77, 35.02  # PROTOCOL.md's origin


def fail(msg):
    print(f"FAIL: {msg}", file=sys.stderr)
    sys.exit(1)


def free_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--daemon", required=True, help="path of the mqnavd binary")
    args = ap.parse_args()
    port = free_port()
    tmp = tempfile.mkdtemp()
    cfg = os.path.join(tmp, "mqnavd.yaml")
    with open(cfg, "w") as f:
        f.write(f"link: {{connection: 'udpin:127.0.0.1:{port}'}}\n")
    daemon = subprocess.Popen([args.daemon, "--config", cfg], stderr=subprocess.PIPE,
                              env={**os.environ, "NO_COLOR": "1"})
    try:
        run(port)
    finally:
        daemon.send_signal(signal.SIGTERM)
        try:
            code = daemon.wait(timeout=5)
        except subprocess.TimeoutExpired:
            daemon.kill()
            fail("mqnavd did not stop on SIGTERM")
    if code != 0:
        fail(f"mqnavd exited with {code}: {daemon.stderr.read().decode()[-2000:]}")
    print("pymavlink peer: all checks passed")


def run(port):
    m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1,
                                   dialect="ardupilotmega")
    mav = m.mav
    # Identity: an onboard controller, component 197, of our system.
    hb, req = None, None
    deadline = time.time() + 5
    while (hb is None or req is None) and time.time() < deadline:
        mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)
        end = time.time() + 0.1
        while time.time() < end:
            msg = m.recv_match(blocking=True, timeout=0.05)
            if msg is None:
                continue
            if msg.get_type() == "HEARTBEAT":
                hb = msg
            elif msg.get_type() == "COMMAND_LONG" and msg.command == mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                req = msg
    if hb is None:
        fail("no HEARTBEAT from mqnavd")
    if (hb.get_srcSystem(), hb.get_srcComponent(), hb.type) != (1, 197, mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER):
        fail(f"HEARTBEAT identity {hb.get_srcSystem()}/{hb.get_srcComponent()} type {hb.type}")
    if req is None:
        fail("no SET_MESSAGE_INTERVAL request")
    mav.gps_global_origin_send(int(LAT * 1e7), int(LON * 1e7), 0)

    boot_us = 3_000_000
    poses, texts = [], []
    for k in range(1200):  # 12 s at 100 Hz: GNSS for 8 s, then lost
        t_us = boot_us + k * 10_000
        mav.raw_imu_send(t_us, 0, 0, -999, 0, 0, 0, 0, 0, 0)
        if k % 10 == 0:
            mav.attitude_send(t_us // 1000, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0)
        if k % 20 == 0 and k < 800:
            mav.gps_raw_int_send(t_us, 3, int(LAT * 1e7), int(LON * 1e7), 0, 65535, 65535, 0, 0, 12,
                                 0, 800, 1500, 0, 0, 0)
        if k % 4 == 3:
            mav.timesync_send(0, k)
            deadline = time.time() + 2
            while True:
                msg = m.recv_match(blocking=True, timeout=max(0.0, deadline - time.time()))
                if msg is None:
                    fail(f"TIMESYNC {k} not answered")
                kind = msg.get_type()
                if kind == "VISION_POSITION_ESTIMATE":
                    poses.append(msg)
                elif kind == "STATUSTEXT":
                    texts.append(msg.text)
                elif kind == "TIMESYNC" and msg.ts1 == k:
                    if not (t_us * 1000 <= msg.tc1 < (t_us + 500_000) * 1000):
                        fail(f"TIMESYNC tc1 {msg.tc1} ns not on the autopilot clock ({t_us} us)")
                    break
    if len(poses) < 300:
        fail(f"only {len(poses)} VISION_POSITION_ESTIMATE")
    for p in poses:
        if p.get_srcComponent() != 197:
            fail("pose from another component")
        cov = list(p.covariance)
        if len(cov) != 21 or not all(math.isfinite(c) for c in cov):
            fail(f"covariance {cov}")
        if not (cov[0] > 0 and cov[6] > 0 and cov[11] > 0 and cov[15] > 0 and cov[18] > 0 and cov[20] > 0):
            fail(f"a variance is not positive: {cov}")
        if p.reset_counter != 0:
            fail(f"reset_counter {p.reset_counter} without a re-anchoring")
        if not (boot_us <= p.usec <= boot_us + 12_000_000):
            fail(f"usec {p.usec} not on the autopilot's clock")
        if abs(p.x) > 2 or abs(p.y) > 2:
            fail(f"at rest at the origin, estimate {p.x:.2f} {p.y:.2f}")
    usecs = [p.usec for p in poses]
    if usecs != sorted(usecs):
        fail("poses out of time order")
    if not any("GNSS lost" in t for t in texts):
        fail(f"no STATUSTEXT of the GNSS loss: {texts}")
    # The variance grows once GNSS is lost.
    if not poses[-1].covariance[0] > poses[len(poses) // 2].covariance[0]:
        fail("position variance did not grow in dead reckoning")
    print(f"pymavlink peer: {len(poses)} poses decoded, texts {texts}")


if __name__ == "__main__":
    main()
