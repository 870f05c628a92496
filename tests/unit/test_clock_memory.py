"""The real-time clock's jitter record: bounded, and its statistics allocate nothing in
proportion to it.

The vehicle writes ``--stats-file`` every second, which calls ``RealtimeClock.jitter_stats``.
That used to build four record-sized numpy temporaries per call, each larger than the last,
and the vehicle's heap grew with them (+0.5 MiB/min RSS in the 10-minute real-time soak;
benchmarks/bench_soak.py --minutes 3 prints the slope). Checked here on allocation sizes
(tracemalloc sees numpy's buffers), never on timing.
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from vehicle.clock import RealtimeClock, percentiles_in_place


def _walls(n: int, seed: int = 7) -> np.ndarray:
    rng = np.random.default_rng(seed)
    late = (rng.random(n) < 0.01) * 0.02  # 1 % of steps 20 ms late
    return np.cumsum(0.004 + rng.normal(size=n) * 1e-4 + late)


def _clock(walls: np.ndarray, max_samples: int = 200_000) -> RealtimeClock:
    c = RealtimeClock(0.004, max_samples=max_samples)
    c.restart(0.0)
    for t in walls:
        c.stepped(float(t))
    return c


@pytest.mark.parametrize("n", [3, 4, 11, 2_000])
def test_jitter_stats_equal_numpy_percentiles(n):
    w = _walls(n)
    c = _clock(w)
    s = c.jitter_stats()
    d = np.diff(w) * 1e6
    dev = np.abs(d - 4000.0)
    assert s["steps"] == n and s["nominal_us"] == 4000.0
    assert s["period_p50_us"] == np.percentile(d, 50)
    assert s["period_p99_us"] == np.percentile(d, 99)
    assert s["abs_dev_p50_us"] == np.percentile(dev, 50)
    assert s["abs_dev_p99_us"] == np.percentile(dev, 99)
    assert s["abs_dev_max_us"] == dev.max()
    assert s["overruns"] == c.overruns


def test_jitter_stats_needs_three_steps():
    assert _clock(_walls(2)).jitter_stats() == {"steps": 2}
    assert _clock(_walls(0)).jitter_stats() == {"steps": 0}


def test_jitter_stats_allocates_nothing_proportional_to_the_record():
    n = 100_000  # the record is 800 kB; the old code peaked at ~3 x that per call
    c = _clock(_walls(n))
    c.jitter_stats()  # first call: numpy's lazy imports, not the record
    peaks = []
    for _ in range(3):  # the vehicle calls it every second
        tracemalloc.start()
        try:
            before, _ = tracemalloc.get_traced_memory()
            c.jitter_stats()
            after, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        peaks.append(peak - before)
        assert after - before < 16 * 1024
    assert max(peaks) < 64 * 1024, peaks  # << 8 B x n = 800 kB


def test_record_is_capped_and_statistics_stay_valid_past_the_cap():
    c = _clock(_walls(1_500), max_samples=1_000)
    s = c.jitter_stats()
    assert s["steps"] == 1_000  # stops recording when full
    d = np.diff(_walls(1_500)[:1_000]) * 1e6
    assert s["period_p50_us"] == np.percentile(d, 50)
    assert c._walls.shape == (1_000,) and c._scratch.shape == (999,)


def test_percentiles_in_place_matches_numpy_and_reorders_only():
    rng = np.random.default_rng(3)
    for m in (1, 2, 5, 100, 1001):
        a = rng.normal(size=m)
        ref = [np.percentile(a, q) for q in (0, 25, 50, 99, 100)]
        b = a.copy()
        got = percentiles_in_place(b, (0.0, 25.0, 50.0, 99.0, 100.0))
        assert got == ref
        assert np.array_equal(np.sort(b), np.sort(a))  # same values, reordered


def test_bad_speed_factor_is_refused():
    with pytest.raises(ValueError, match="speed factor"):
        RealtimeClock(0.004, speed_factor=0.0)
