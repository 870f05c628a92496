"""OffboardCore: the socket-free per-sample path the daemon and the mirror share."""

import math

import numpy as np
import pytest

from quadsto_sitl.actuation import ActuationScales
from quadsto_sitl.cascade import CascadeConfig
from quadsto_sitl.offboard_core import OffboardCore, TelemetryBounds
from quadsto_sitl.params import ConfigError, load_airframe
from quadsto_sitl.sitl_mirror import MirrorSetup, float32_scales, make_vehicle, run_mirror
from quadsto_sitl.trajectories import helix, hover

AF = load_airframe()
SCALES = float32_scales(ActuationScales.from_airframe(AF))
LEVEL = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
NAN3 = (math.nan,) * 3


def core(traj=None, **kw):
    cfg = CascadeConfig(**kw)
    return OffboardCore(AF, traj or hover((0.0, 0.0, 1.0)), cfg, SCALES, 5.0, 0.001)


def test_idle_before_start_then_trajectory_clock_from_the_first_sample_after_start():
    c = core()
    out = c.process(10, LEVEL, LEVEL)
    assert np.all(out == 0.0) and not c.flying
    c.start()
    out = c.process(11, LEVEL, LEVEL)
    assert c.start_ms == 11 and c.t_s == 0.0
    assert out[3] > 0.3  # thrust to climb to 1 m
    c.process(13, LEVEL, LEVEL)
    assert c.t_s == pytest.approx(0.002)
    assert c.counters.lost == 1  # ms 12 never came


def test_controls_are_float32_exact_and_in_range():
    c = core(hover((30.0, -40.0, 20.0)), estimator="measured")
    c.start()
    out = c.process(0, (0.2, -0.1, 0.5, 1.0, -2.0, 0.3), (1.0, 2.0, -3.0, 0.5, 0.1, -0.2))
    assert out.shape == (8,)
    assert np.all(np.float32(out).astype(np.float64) == out) or \
        np.allclose(np.float32(out), out, rtol=1e-15, atol=0)
    assert np.all(np.abs(out[:3]) <= 1.0) and 0.0 <= out[3] <= 1.0 and np.all(out[4:] == 0)


@pytest.mark.parametrize("att, pos, counter", [
    ((math.nan, 0, 0, 0, 0, 0), LEVEL, "nonfinite"),
    (LEVEL, (0, math.inf, 0, 0, 0, 0), "nonfinite"),
    (LEVEL, (0, 0, 0, math.inf, 0, 0), "nonfinite"),
    ((0, 0, 7.0, 0, 0, 0), LEVEL, "absurd"),            # yaw beyond pi
    ((0, 2.0, 0, 0, 0, 0), LEVEL, "absurd"),            # pitch beyond pi/2
    (LEVEL, (1e6, 0, 0, 0, 0, 0), "absurd"),
    ((0, 0, 0, 5e3, 0, 0), LEVEL, "absurd"),
])
def test_bad_samples_are_skipped_counted_and_change_nothing(att, pos, counter):
    c = core()
    c.start()
    c.process(0, LEVEL, LEVEL)
    before = c.ctrl.state.copy(), c.controls.copy()
    assert c.process(1, att, pos) is None
    assert c.metrics()["rejected"][counter] == 1 and c.counters.rejected == 1
    assert np.array_equal(c.ctrl.state, before[0]) and np.array_equal(c.controls, before[1])
    assert c.process(2, LEVEL, LEVEL) is not None  # the next good one is used


def test_stale_and_duplicate_samples():
    c = core()
    c.start()
    c.process(5, LEVEL, LEVEL)
    assert c.process(5, LEVEL, LEVEL) is None and c.counters.duplicates == 1
    assert c.process(3, LEVEL, LEVEL) is None and c.counters.rejected_stale == 1
    assert c.counters.rejected == 1  # duplicates are re-sends, not rejections


def test_measured_estimator_skips_samples_without_velocities():
    c = core(estimator="measured")
    c.start()
    assert c.process(0, (0, 0, 0, *NAN3), (0, 0, 0, *NAN3)) is None
    assert c.counters.rejected_no_velocity == 1 and not c.flying
    # The STO needs none.
    s = core()
    s.start()
    assert s.process(0, (0, 0, 0, *NAN3), (0, 0, 0, *NAN3)) is not None


def test_frames_east_offset_rolls_left_and_low_vehicle_climbs():
    """NED y > 0 (east of the target) must command a negative roll (towards west)."""
    c = core(hover((0.0, 0.0, 1.0)), estimator="measured")
    c.start()
    out = c.process(0, LEVEL, (0.0, 2.0, -1.0, 0.0, 0.0, 0.0))
    assert c.y[4] == -2.0 and c.y[5] == 1.0  # paper frame: y west, z up
    assert c.reference[0] < 0.0 and out[0] < 0.0
    c = core(hover((0.0, 0.0, 1.0)), estimator="measured")
    c.start()
    out = c.process(0, LEVEL, (2.0, 0.0, -1.0, 0.0, 0.0, 0.0))  # north of target: fly back
    # Backwards = nose up: paper theta < 0 (Ry(theta) tips the thrust to +x for theta > 0),
    # i.e. NED pitch > 0, so the FRD pitch torque is positive.
    assert c.reference[1] < 0.0 and out[1] > 0.0


def test_yaw_is_unwrapped_across_pi():
    c = core(estimator="measured")
    c.start()
    for k, yaw in enumerate((3.1, -3.13, -3.1)):
        c.process(k, (0.0, 0.0, yaw, 0.0, 0.0, 0.0), LEVEL)
    assert c.y[2] == pytest.approx(-(2 * math.pi - 3.1), abs=1e-9)  # paper psi = -yaw, continuous


def test_gap_restarts_observer_keeps_metrics():
    c = OffboardCore(AF, hover((0, 0, 1.0)), CascadeConfig(), SCALES, 5.0, 0.001,
                     bounds=TelemetryBounds(max_gap_s=0.1))
    c.start()
    for k in range(50):
        c.process(k, LEVEL, LEVEL)
    ise = c.metrics()["ise"]["z"]
    c.process(400, LEVEL, LEVEL)
    assert c.counters.resyncs == 1 and c.counters.lost == 350
    assert c.metrics()["ise"]["z"] > ise


def _fly(v, c, max_steps, until=lambda: False):
    """Arm v, start c and close the loop in-process for at most max_steps or until until()."""
    v.arm()
    c.start()
    for _ in range(max_steps):
        t = v.telemetry()
        out = c.process(t.time_boot_ms, t.attitude, t.local_ned)
        v.submit_setpoint(np.float32(out).astype(float), t.time_usec)
        v.step()
        if until():
            break


def test_end_phase_freezes_metrics_and_holds_the_last_reference():
    v = make_vehicle(AF, MirrorSetup(sensors="partial"))
    c = OffboardCore(AF, helix(), CascadeConfig(), SCALES, 2.0, 0.001)
    _fly(v, c, 3000)
    assert c.finished and c.metrics()["steps"] == 2000
    r2, _, _ = helix().evaluate(2.0)
    assert np.allclose(c.reference[3:], r2[3:])


def test_land_end_mode_reaches_the_ground():
    v = make_vehicle(AF, MirrorSetup(sensors="partial"))
    c = OffboardCore(AF, hover((0.0, 0.0, 1.0)), CascadeConfig(), SCALES, 3.0, 0.001, end="land")
    _fly(v, c, 8000, until=lambda: c.landed)
    assert c.landed and v.plant.x[2] < 0.05


def test_bad_configuration():
    with pytest.raises(ConfigError):
        OffboardCore(AF, helix(), CascadeConfig(), SCALES, 5.0, end="crash")
    with pytest.raises(ConfigError):
        OffboardCore(AF, helix(), CascadeConfig(), SCALES, 0.0)


def test_mirror_matches_itself_bit_for_bit_and_start_offset_changes_nothing():
    a = run_mirror(AF, helix(), CascadeConfig(), 3.0, MirrorSetup(start_ms=0))
    b = run_mirror(AF, helix(), CascadeConfig(), 3.0, MirrorSetup(start_ms=37))
    assert a["ise"] == b["ise"] and a["iae"] == b["iae"]
