"""hz / bw statistics against closed forms."""
import math

import numpy as np
import pytest

from mobi_cli.stats import BandwidthWindow, RateWindow


def test_even_arrivals_match_ros2cli():
    w = RateWindow(100)
    for k in range(50):
        w.add(10.0 + 0.02 * k)
    s = w.stats()
    assert s.rate == pytest.approx(49 / (0.02 * 49), rel=1e-9)     # (n - 1) / span
    assert s.min_s == pytest.approx(0.02) and s.max_s == pytest.approx(0.02)
    assert s.std_s == pytest.approx(0.0, abs=1e-9) and s.window == 50
    assert s.format().splitlines()[0] == "average rate: 50.000"
    assert s.format().splitlines()[1].startswith("\tmin: 0.020s max: 0.020s std dev: 0.00000s window: 50")


@pytest.mark.parametrize("offset", [0, 5, 13, 23])
def test_bursts_read_at_their_true_rate(offset):
    """24 readings every 0.2 s arriving together (the sim's sonar at rate 0): 120 Hz, whichever
    reading of a burst the window starts at."""
    w = RateWindow(24 * 20 - offset)
    for b in range(40):
        for _ in range(24):
            w.add(0.2 * b)
    assert w.stats().rate == pytest.approx(120.0, rel=0.01)
    assert w.stats().min_s == 0.0 and w.stats().max_s == pytest.approx(0.2)


def test_jittered_arrivals():
    rng = np.random.default_rng(3)
    w = RateWindow(10000)
    for t in np.arange(2000) * 0.01 + rng.normal(0, 0.002, 2000):
        w.add(float(t))
    assert w.stats().rate == pytest.approx(100.0, rel=0.005)


def test_window_and_clock_reset():
    w = RateWindow(3)
    for t in (0.0, 1.0, 2.0, 2.5, 3.0):
        w.add(t)
    assert w.stats().window == 3 and w.stats().rate == pytest.approx(2.0)
    w.add(0.0)                          # a restarted sim: the window starts again
    assert w.backwards == 1 and w.stats() is None
    assert RateWindow(5).stats() is None
    with pytest.raises(ValueError):
        RateWindow(1)


def test_bandwidth():
    w = BandwidthWindow(10)
    for k in range(5):
        w.add(k * 0.5, 1000 + k)
    s = w.stats()
    assert s.bytes_per_s == pytest.approx((1001 + 1002 + 1003 + 1004) / 2.0)
    assert (s.min, s.max, s.count) == (1000, 1004, 5) and math.isclose(s.mean, 1002)
    assert s.format().splitlines()[0] == "2.00 KB/s from 5 messages"


def test_rate_counts_lost_messages_by_their_sequence_numbers():
    """A best-effort reader that fell behind: every third message of a 100 Hz stream lost. The rate
    from the publisher's sequence numbers stays 100 Hz and the loss is reported; without sequence
    numbers the received rate is 2/3 of it."""
    from mobi_cli.stats import RateWindow
    with_seq, without = RateWindow(1000), RateWindow(1000)
    for k in range(300):
        if k % 3 == 2:
            continue
        with_seq.add(k * 0.01, seq=k + 1)
        without.add(k * 0.01)
    assert with_seq.stats().rate == pytest.approx(100.0, rel=1e-3)
    assert with_seq.lost() == 99
    assert without.stats().rate == pytest.approx(200.0 / 3, rel=0.02) and without.lost() == 0


def test_several_publishers_fall_back_to_counting():
    from mobi_cli.stats import RateWindow
    w = RateWindow(1000)
    for k in range(200):                       # two publishers, 50 Hz each, sequences interleaved
        w.add(k * 0.01, seq=k // 2 + 1 + (1000 if k % 2 else 0))
    assert w.lost() == 0 and w.stats().rate == pytest.approx(100.0, rel=1e-3)
