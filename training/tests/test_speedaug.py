import numpy as np

from mqnav_training.data import Windows
from mqnav_training.speedaug import lowpass, time_scales, vibration_as_recorded


def _sines(freqs_amps, n=1):
    t = np.arange(120) / 120.0
    x = sum(a * np.sin(2 * np.pi * f * t) for f, a in freqs_amps)
    return np.broadcast_to(x, (n, 6, 120)).astype(np.float32).copy()


def test_lowpass_keeps_the_slow_part_and_removes_the_fast():
    slow, fast = _sines([(1.0, 2.0)]), _sines([(40.0, 3.0)])
    out = lowpass(slow + fast + 5.0, 10.0)
    np.testing.assert_allclose(out, slow + 5.0, atol=1e-4)


def test_vibration_as_recorded_swaps_the_high_band():
    # recorded: motion at 1 Hz + vibration at 40 Hz; its time-scaled copy: the motion faster and
    # bigger, the vibration amplified and shifted (as time_scaled_windows makes it)
    rec = _sines([(1.0, 1.0), (40.0, 2.0)])
    scaled = _sines([(2.0, 1.56), (50.0, 3.12)])  # whole cycles per window: no leakage
    meta = [{"path": "p", "imu": 1, "start": 0, "time_scale": 1.0},
            {"path": "p", "imu": 1, "start": 0, "time_scale": 1.25},
            {"path": "p", "imu": 1, "start": 60, "time_scale": 1.25}]  # no recorded window: dropped
    w = Windows(np.concatenate([rec, scaled, scaled]), np.zeros((3, 5)), meta)
    out = vibration_as_recorded(w, 10.0)
    assert len(out) == 2 and time_scales(out).tolist() == [1.0, 1.25]
    np.testing.assert_array_equal(out.inputs[0], rec[0])
    np.testing.assert_allclose(out.inputs[1], _sines([(2.0, 1.56), (40.0, 2.0)])[0], atol=1e-4)
