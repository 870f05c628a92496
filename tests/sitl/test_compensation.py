"""Active disturbance compensation: the estimators converge, the bound and the divergence switch
work, bad values are one-line errors, and the targets of issue 12 hold offline."""

import json
import math

import numpy as np
import pytest

from quadsto_sitl import paper
from quadsto_sitl.cascade import CascadeConfig, CascadeController, config_from_mapping
from quadsto_sitl.compensation import KP, OFF, ON, WAITING, CompensationConfig, compensated, \
    eso_step, gate_step, lowpass_step
from quadsto_sitl.observer import sto_explicit_step, sto_implicit_step
from quadsto_sitl.params import ConfigError, load_airframe
from quadsto_sitl.scenario import load_scenario, run_scenario
from quadsto_sitl.trajectories import hover

AF = load_airframe()


def _estimate(kind, disturbance, h, t_end=4.0):
    """Plant x'' = -x + d(t) (observer knows -x); returns t, d and the estimate d_hat."""
    n = int(round(t_end / h))
    x, v = 0.3, 0.0
    z1h, z2h, z3h = np.array([x]), np.array([v]), np.zeros(1)
    lam, alpha, inj, dh = np.array([16.0]), np.array([8.0]), np.zeros(1), np.zeros(1)
    out = np.empty((n, 3))
    for k in range(n):
        t = k * h
        d = disturbance(t)
        f = np.array([-x])
        if kind == "implicit":
            x, v = x + h * v, v + h * (-x + d)
            sto_implicit_step(z1h, z2h, np.array([x]), np.array([-x]), lam, alpha, h, inj)
            lowpass_step(dh, inj, 0.005, h)
        elif kind == "explicit":
            sto_explicit_step(z1h, z2h, np.array([x]), f, lam, alpha, h, inj)
            lowpass_step(dh, inj, 0.005, h)
            x, v = x + h * v, v + h * (-x + d)
        else:
            eso_step(z1h, z2h, z3h, np.array([x]), f, 30.0, h)
            dh[0] = z3h[0]
            x, v = x + h * v, v + h * (-x + d)
        out[k] = (t, d, dh[0])
    return out


# Stated bounds on d_hat - d over t >= 2 s: (max, RMS, |mean|). The explicit STO's filtered
# injection is zero-mean but keeps a ripple (its sign term switches +-alpha in bursts); the
# implicit one lags a 1 Hz sinusoid by omega tau; the ESO has neither.
CASES = {"constant": (lambda t: 1.5, {"explicit": (0.4, 0.15, 0.01), "implicit": (0.01, 0.005, 0.002),
                                      "eso": (0.01, 0.005, 0.001)}),
         "sinusoid": (lambda t: 2.0 * math.cos(2 * math.pi * t),
                      {"explicit": (1.0, 0.2, 0.01), "implicit": (0.1, 0.07, 0.005),
                       "eso": (0.02, 0.005, 0.001)})}


@pytest.mark.parametrize("kind,h", [("explicit", 1e-4), ("implicit", 1e-3), ("eso", 1e-4)])
@pytest.mark.parametrize("case", list(CASES))
def test_estimator_converges_to_a_known_disturbance(kind, h, case):
    d_of_t, tol = CASES[case]
    out = _estimate(kind, d_of_t, h)
    late = out[out[:, 0] >= 2.0]
    err = late[:, 2] - late[:, 1]
    t_max, t_rms, t_mean = tol[kind]
    assert np.abs(err).max() < t_max and np.sqrt(np.mean(err ** 2)) < t_rms, (kind, case)
    assert abs(err.mean()) < t_mean, (kind, case, err.mean())
    early = out[out[:, 0] < 0.01]
    assert np.abs(early[:, 2] - early[:, 1]).max() > 0.9  # it did have to converge


def test_bound_clamps_and_divergence_switches_off():
    kp = CompensationConfig("sto", bound=2.0, divergence=10.0).packed()
    on = np.full(6, ON)
    dh = np.array([5.0, -5.0, 1.0, 11.0, np.nan, 0.0])
    acc = [compensated(1.0, i, dh, kp, on) for i in range(6)]
    assert acc[:3] == [1.0 - 2.0, 1.0 + 2.0, 0.0]           # bounded at +-2
    assert acc[3] == 1.0 and acc[4] == 1.0 and on[3] == OFF and on[4] == OFF
    assert on[5] == ON and acc[5] == 1.0
    dh[3] = 0.5  # an estimate back in range does not switch a diverged channel on again
    assert compensated(1.0, 3, dh, kp, on) == 1.0 and on[3] == OFF
    waiting = np.full(6, WAITING)
    assert compensated(1.0, 0, dh, kp, waiting) == 1.0      # not before the observer converged


def test_gate_waits_for_the_observer_to_stay_converged():
    kp = CompensationConfig("sto", gate=1e-3, gate_s=0.01).packed()
    on, t_in = np.full(2, WAITING), np.zeros(2)
    z1 = np.zeros(2)
    for k in range(20):
        z1h = np.array([0.0, 0.0 if k % 2 else 0.1])  # channel 1 crosses zero, never stays
        gate_step(on, t_in, z1, z1h, kp, 1e-3)
    assert on[0] == ON and on[1] == WAITING
    assert KP.size == len(kp)


def _rms(sc_name, comp, doc=None, extra=()):
    sc = load_scenario(sc_name, [f"controller.compensation={comp}", *extra], doc)
    return run_scenario(sc)


def test_divergence_switch_in_the_engine_counts_and_falls_back_to_passive():
    doc = paper.suite_file("strong_sinusoid")
    passive = _rms("case2", "none", doc)
    tripped = _rms("case2", "sto", doc, ["controller.compensation_bound=0.1",
                                         "controller.compensation_divergence=0.2"])
    assert tripped.compensation_off_events == 6 and passive.compensation_off_events == 0
    # Switched off before its first use: the flight is the passive one, bit for bit.
    assert tripped.iae.tolist() == passive.iae.tolist()


def test_strong_suite_eso_is_ten_times_better_in_every_state_and_case3_no_worse():
    doc = paper.suite_file("strong_sinusoid")
    passive, eso = _rms("case2", "none", doc), _rms("case2", "eso", doc)
    gain = passive.rms_settled() / eso.rms_settled()
    assert np.all(gain >= 10.0), gain
    assert np.all(passive.rms_settled() > 1e-2)  # the passive scheme really degrades there
    base = _rms("case3", "none")
    for comp in ("sto", "eso"):
        r = _rms("case3", comp)
        assert np.all(r.iae <= 1.05 * base.iae), (comp, r.iae / base.iae)
        assert np.all(r.rms_settled() <= 1.05 * base.rms_settled()), comp
        assert r.compensation_off_events == 0


def test_cascade_switches_a_diverging_channel_off_and_counts_it():
    cfg = CascadeConfig(estimator="measured", compensation="sto", compensation_bound=5.0,
                        compensation_divergence=6.0, compensation_gate_s=0.05)
    c = CascadeController(AF, hover((0.0, 0.0, 0.0)), cfg)
    y, v = np.zeros(6), np.zeros(6)
    for k in range(200):
        c.step(y, v, k * 1e-3, 1e-3)
    assert c.metrics()["compensation_off_events"] == 0
    y[3] = 2.0  # a position jump the model cannot explain: the injection saturates at alpha = 8
    for k in range(200, 400):
        c.step(y, v, k * 1e-3, 1e-3)
    m = c.metrics()
    assert m["compensation_off_events"] >= 1 and m["compensation"] == "sto"
    c.reset(metrics=False)  # a resynchronisation restarts the observer, keeps the count
    c.step(y, v, 0.4, 1e-3)
    assert c.metrics()["compensation_off_events"] == m["compensation_off_events"]
    assert np.all(c.disturbance_estimate == 0.0)


@pytest.mark.parametrize("kw,msg", [
    ({"compensation": "magic"}, "compensation must be one of none, sto, eso"),
    ({"eso_lipschitz": -1.0}, "eso_lipschitz must be a finite number > 0"),
    ({"compensation_bound": -1.0}, "compensation_bound must be > 0"),
    ({"compensation_bound": [1.0, 2.0]}, "compensation_bound must be a number or six numbers"),
    ({"compensation_filter_s": float("nan")}, "compensation_filter_s must be a finite number >= 0"),
    ({"compensation_divergence": 1.0}, "must exceed the bound"),
    ({"compensation_gate": -1e-3}, "compensation_gate must be a finite number > 0"),
    ({"compensation_gate_s": -0.1}, "compensation_gate_s must be a finite number >= 0"),
])
def test_bad_values_are_one_line_errors(kw, msg):
    with pytest.raises(ConfigError, match=msg) as exc:
        config_from_mapping(kw)
    assert "\n" not in str(exc.value) and str(exc.value).startswith("cascade.")
    key, val = next(iter(kw.items()))
    literal = "nan" if isinstance(val, float) and math.isnan(val) else json.dumps(val)  # TOML
    with pytest.raises(ConfigError, match=msg):
        load_scenario("case3", [f"controller.{key}={literal}"])


def run_cli(*args):
    import subprocess
    import sys
    return subprocess.run([sys.executable, "-m", "quadsto_sitl.cli", *args], capture_output=True,
                          text=True, timeout=300)


def test_simulate_json_has_rms_settled_and_settle_s(tmp_path):
    args = ("simulate", "--scenario", "case2", "--disturbance", paper.suite_file("step"),
            "--set", "sim.duration_s=8", "--set", "controller.compensation=eso", "--json")
    a = json.loads(run_cli(*args).stdout)
    b = json.loads(run_cli(*args, "--settle-s", "7", "--out", str(tmp_path / "out")).stdout)
    assert a["settle_s"] == 5.0 and b["settle_s"] == 7.0
    for s in ("phi", "x", "z"):
        assert 0 < a["metrics"][s]["rms_settled"] < a["metrics"][s]["rms"]
        assert a["metrics"][s]["rms_settled"] != b["metrics"][s]["rms_settled"]
    assert a["scenario"]["controller"]["compensation"] == "eso"
    png = tmp_path / "out" / "disturbance.png"
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    bad = run_cli("simulate", "--settle-s", "-1")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "settle_s" in bad.stderr
    bad = run_cli("simulate", "--set", "controller.compensation=magic")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "none, sto, eso" in bad.stderr


def test_offboard_compensation_option_is_checked(tmp_path):
    p = run_cli("offboard", "--compensation", "magic")
    assert p.returncode == 2 and "invalid choice" in p.stderr
    for body, msg in (('compensation = "magic"', "cascade.compensation must be one of"),
                      ('compensation = "eso"\neso_lipschitz = -2', "cascade.eso_lipschitz must be")):
        cfg = tmp_path / "c.toml"
        cfg.write_text(f"[cascade]\n{body}\n")
        p = run_cli("offboard", "--config", str(cfg))
        assert p.returncode == 2 and msg in p.stderr and p.stderr.count("\n") == 1, p.stderr


def _torque_hover(comp, roll_nm, yaw_nm):
    from quadsto_sitl import disturbances
    from quadsto_sitl.sitl_mirror import MirrorSetup, run_mirror

    doc = {"version": 1, "disturbances": [
        {"type": "step", "target": "torque", "axis": "x", "amplitude": roll_nm, "start_s": 1.0},
        {"type": "step", "target": "torque", "axis": "z", "amplitude": yaw_nm, "start_s": 1.0}]}
    return run_mirror(AF, hover((0.0, 0.0, 1.0)), CascadeConfig(compensation=comp, late_start_s=2.0),
                      4.0, MirrorSetup(), disturbances.parse_mapping(doc).table)


def test_cascade_attitude_loop_compensates_body_torques():
    # 0.05 N m on roll and yaw: 4.3 and 2.2 rad/s^2, inside the STO's alpha = 8.
    base = _torque_hover("none", 0.05, 0.05)
    for comp in ("sto", "eso"):
        m = _torque_hover(comp, 0.05, 0.05)
        assert m["rms"]["phi"] < base["rms"]["phi"] / 3 and m["rms"]["psi"] < base["rms"]["psi"] / 3
        assert m["compensation_off_events"] == 0
    # 0.3 N m roll (26 rad/s^2, beyond alpha: the STO's injection saturates and cannot follow)
    # plus 0.1 N m yaw: the passive cascade loses the hover, the ESO holds it.
    lost, held = _torque_hover("none", 0.3, 0.1), _torque_hover("eso", 0.3, 0.1)
    assert lost["position_rms_m"] > 2.0 and held["position_rms_m"] < 0.5


def test_daemon_config_carries_the_compensation_into_the_cascade(tmp_path):
    from quadsto_sitl.cli import build_parser
    from quadsto_sitl.offboard.config import DaemonConfig, load_config

    ns = build_parser("offboard").parse_args(["offboard", "--compensation", "eso"])
    cfg = DaemonConfig.from_args(ns)
    assert cfg.compensation == "eso" and load_config(cfg)[1].compensation == "eso"
    toml = tmp_path / "c.toml"
    toml.write_text('[cascade]\ncompensation = "sto"\ncompensation_bound = [20, 20, 20, 3, 3, 3]\n')
    ns = build_parser("offboard").parse_args(["offboard", "--config", str(toml)])
    cascade = load_config(DaemonConfig.from_args(ns))[1]
    assert cascade.compensation == "sto" and cascade.compensation_bound == (20, 20, 20, 3, 3, 3)
    ns = build_parser("offboard").parse_args(["offboard", "--config", str(toml),
                                              "--compensation", "none"])
    assert load_config(DaemonConfig.from_args(ns))[1].compensation == "none"  # the option wins
