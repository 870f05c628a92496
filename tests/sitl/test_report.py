"""`quadsto-gcs report`: tlog reading (our writer, corruption, MAVProxy) and metrics from it.

A synthetic flight with a known error history e(t) is written in NED as the vehicle sends it;
the report must recover the paper-frame metrics of -e(t) (float32 rounding only). Then tlogs
written by a live vehicle and by MAVProxy connected to one.
"""

from __future__ import annotations

import json
import math
import os
import time

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as m2  # noqa: E402

from gcs_tools import report  # noqa: E402
from gcs_tools.cli import main as gcs_main  # noqa: E402
from gcs_tools.tlog import load_flight  # noqa: E402
from quadsto_sitl import frames  # noqa: E402
from quadsto_sitl.mavwire.tlog import TlogError, TlogStats, TlogWriter, iter_tlog  # noqa: E402
from quadsto_sitl.metrics import tracking_metrics  # noqa: E402
from quadsto_sitl.procs import stop_process  # noqa: E402
from quadsto_sitl.trajectories import Trajectory  # noqa: E402

T_ARM_S = 2.0
ERR_AMP = 0.02 * np.arange(1, 7)


def _packed(mav, msg):
    msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256  # as MAVLink.send does
    return msg


def synthetic_tlog(path, *, dt_s=0.01, duration_s=8.0, junk=False, other_system=False,
                   pos_every=2, sto=False):
    """Vehicle sysid 1 arms at boot 2 s; states = reference + ERR_AMP cos(t - 2 s)."""
    mav = m2.MAVLink(None, srcSystem=1, srcComponent=1)
    other = m2.MAVLink(None, srcSystem=7, srcComponent=1)
    gcs = m2.MAVLink(None, srcSystem=255, srcComponent=190)
    ctl = m2.MAVLink(None, srcSystem=245, srcComponent=191)
    traj = Trajectory("helix")
    wall = 1.75e9
    expected_t, expected_err = [], []
    with TlogWriter(path) as w:
        w.write_message(_packed(gcs, gcs.heartbeat_encode(m2.MAV_TYPE_GCS, 8, 0, 0, 0)), wall)
        for k in range(int(round(duration_s / dt_s))):
            tb = k * dt_s
            wall += dt_s
            armed = tb >= T_ARM_S
            if k % 50 == 0:
                hb = mav.heartbeat_encode(m2.MAV_TYPE_QUADROTOR, 12,
                                          m2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0, 0,
                                          m2.MAV_STATE_ACTIVE if armed else m2.MAV_STATE_STANDBY)
                w.write_message(_packed(mav, hb), wall)
            tr = max(tb - T_ARM_S, 0.0)
            r, _, ddr = traj.evaluate(tr)
            r[0], r[1] = report.flat_attitude(ddr[3:], r[2])
            e = ERR_AMP * math.cos(tr)
            q = r + e
            roll, pitch, yaw = frames.euler_ned_from_paper(*q[:3])
            ms = int(round(tb * 1000))
            w.write_message(_packed(mav, mav.attitude_encode(ms, roll, pitch, yaw, 0.0, 0.0, 0.0)),
                            wall)
            if k % pos_every == 0:
                p = frames.vec_ned_from_paper(q[3:])
                w.write_message(_packed(mav, mav.local_position_ned_encode(ms, *p, 0.0, 0.0, 0.0)),
                                wall)
                if armed:
                    expected_t.append(tr)
                    expected_err.append(-e)
            if armed:
                w.write_message(_packed(mav, mav.actuator_control_target_encode(
                    ms * 1000, 0, [0.0, 0.0, 0.0, 0.55, 0.0, 0.0, 0.0, 0.0])), wall)
            if sto and armed:  # the daemon's estimates: truth + 0.01, roll/pitch refs + 0.003
                data = [0.0] * 58
                data[0:6] = [0.01] * 6
                data[12:18] = (r + np.array([0.003, 0.003, 0, 0, 0, 0])).tolist()
                w.write_message(_packed(ctl, ctl.debug_float_array_encode(ms * 1000, b"sto", 1,
                                                                            data)), wall)
            if other_system:
                w.write_message(_packed(other, other.attitude_encode(ms, 1.0, 1.0, 1.0, 0, 0, 0)),
                                wall)
            if junk and k == 300:
                w.write_frame(b"\xfd\x10garbage that is not a frame\xfe\x01\x02", wall)
            if junk and k == 400:  # well-formed frame, id unknown to every dialect
                w.write_frame(bytes([0xFD, 2, 0, 0, 9, 1, 1, 0xDE, 0xBC, 0x0A, 5, 6, 0x11, 0x22]),
                              wall)
    return np.array(expected_t), np.array(expected_err)


def test_metrics_from_a_synthetic_tlog_match_the_known_error(tmp_path):
    t, err = synthetic_tlog(tmp_path / "f.tlog")
    an = report.analyse(load_flight(tmp_path / "f.tlog"), Trajectory("helix"))
    assert an.t0_source == "first setpoint" and an.t0_boot_s == pytest.approx(T_ARM_S)
    np.testing.assert_allclose(an.t_s, t, atol=1e-9)
    np.testing.assert_allclose(an.r - an.q, err, atol=2e-6)  # float32 on the wire
    want = tracking_metrics(t, err)
    for name, m in an.metrics.items():
        for k in ("ise", "iae", "rms"):
            assert m[k] == pytest.approx(want[name][k], rel=1e-4, abs=1e-9), (name, k)


def test_attitude_at_another_rate_is_interpolated(tmp_path):
    t, err = synthetic_tlog(tmp_path / "f.tlog", pos_every=3)
    fl = load_flight(tmp_path / "f.tlog")
    assert fl.att.shape[0] > 2.5 * fl.pos.shape[0]
    an = report.analyse(fl, Trajectory("helix"))
    np.testing.assert_allclose(an.t_s, t, atol=1e-9)
    np.testing.assert_allclose(an.r - an.q, err, atol=2e-6)


def test_arming_as_time_origin_is_the_telemetry_time_of_the_armed_heartbeat(tmp_path):
    synthetic_tlog(tmp_path / "f.tlog", dt_s=0.01)
    an = report.analyse(load_flight(tmp_path / "f.tlog"), Trajectory("helix"), t0="arm")
    # HEARTBEAT has no time field: it gets the boot time of the telemetry just before it.
    assert an.t0_source == "arming" and T_ARM_S - 0.0101 <= an.t0_boot_s <= T_ARM_S
    assert an.t_s[0] >= 0.0
    given = report.analyse(load_flight(tmp_path / "f.tlog"), Trajectory("helix"), t0="3.5")
    assert given.t0_source == "given" and given.t_s[0] == pytest.approx(0.0)
    assert given.t_s.size < an.t_s.size


def test_controller_estimates_and_attitude_references_are_used_when_logged(tmp_path):
    t, err = synthetic_tlog(tmp_path / "f.tlog", sto=True)
    an = report.analyse(load_flight(tmp_path / "f.tlog"), Trajectory("helix"))
    assert an.attitude_reference.startswith("controller") and an.vhat is not None
    np.testing.assert_allclose(an.vhat, 0.01, atol=1e-7)
    np.testing.assert_allclose(an.v, 0.0, atol=1e-7)
    want = err.copy()
    want[:, :2] += 0.003
    np.testing.assert_allclose(an.r - an.q, want, atol=3e-6)
    doc = report.write_report(an, tmp_path / "rep", "f.tlog")
    assert (tmp_path / "rep" / "sto.png").stat().st_size > 0 and doc["observer_estimates"]


def test_reader_skips_junk_other_systems_and_a_truncated_tail(tmp_path):
    path = tmp_path / "f.tlog"
    synthetic_tlog(path, junk=True, other_system=True)
    clean = tmp_path / "clean.tlog"
    synthetic_tlog(clean, other_system=True)
    n_clean = sum(1 for _ in iter_tlog(clean))
    st = TlogStats()
    assert sum(1 for _ in iter_tlog(path, st)) == n_clean  # nothing intact lost
    assert st.skipped_bytes > 0 and st.unknown == 1
    data = path.read_bytes()
    path.write_bytes(data[:-7])  # cut in the middle of the last frame
    st2 = TlogStats()
    assert sum(1 for _ in iter_tlog(path, st2)) == n_clean - 1
    assert st2.truncated_tail_bytes > 0
    fl = load_flight(path)
    assert fl.sysid == 1 and np.all(np.abs(fl.att[:, 0]) < 0.5)  # sysid 7's roll = 1 ignored


def test_cli_writes_report_figures_and_json(tmp_path, capsys):
    synthetic_tlog(tmp_path / "f.tlog")
    out = tmp_path / "rep"
    assert gcs_main(["report", str(tmp_path / "f.tlog"), "--out", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["t0_source"] == "first setpoint" and doc["samples"] > 100
    for name in ("report.md", "metrics.json", "tracking.png", "path3d.png", "errors.png"):
        assert (out / name).stat().st_size > 0, name
    assert json.loads((out / "metrics.json").read_text())["metrics"] == doc["metrics"]
    text = (out / "report.md").read_text()
    assert "| x |" in text and "![tracking](tracking.png)" in text


def test_bad_inputs_give_one_line_and_exit_2(tmp_path, capsys):
    assert gcs_main(["report", str(tmp_path / "missing.tlog")]) == 2
    assert "missing.tlog" in capsys.readouterr().err
    (tmp_path / "noise.tlog").write_bytes(os.urandom(4096))
    assert gcs_main(["report", str(tmp_path / "noise.tlog")]) == 2
    assert "no MAVLink frame" in capsys.readouterr().err
    synthetic_tlog(tmp_path / "f.tlog")
    assert gcs_main(["report", str(tmp_path / "f.tlog"), "--t0", "soon"]) == 2
    assert "--t0" in capsys.readouterr().err
    assert gcs_main(["report", str(tmp_path / "f.tlog"), "--t0", "500"]) == 2
    assert "fewer than 2 samples" in capsys.readouterr().err
    with pytest.raises(TlogError):
        report.analyse(load_flight(tmp_path / "f.tlog"), Trajectory("helix"), t0="1e9")


# ------------------------------------------------------------------ live vehicle tlogs

@pytest.mark.sitl
@pytest.mark.parametrize("trajectory", ["helix", "figure8"])
def test_report_of_a_vehicle_tlog_reproduces_the_daemon_metrics(sitl_flight, tmp_path, capsys,
                                                                trajectory):
    # estimates every control step (4 ms): the tracked roll/pitch references are all in the tlog
    flight = sitl_flight(duration_s=6.0, trajectory=trajectory,
                         daemon_args=("--estimates-rate-hz", "250"))
    s = flight.summary
    out = tmp_path / "rep"
    assert gcs_main(["report", str(flight.tlog), "--out", str(out), "--json", "--trajectory",
                     trajectory, "--duration-s", str(s["duration_s"])]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["t0_source"] == "first setpoint"
    assert doc["t0_boot_s"] == pytest.approx(s["start_ms"] / 1000, abs=1e-9)
    assert doc["attitude_reference"].startswith("controller") and doc["observer_estimates"]
    for ch in ("phi", "theta", "psi", "x", "y", "z"):  # same samples, same sums
        for k in ("ise", "iae"):
            assert doc["metrics"][ch][k] == pytest.approx(s[k][ch], rel=1e-5), (ch, k)
    assert doc["position_rms_m"] == pytest.approx(s["position_rms_m"], rel=1e-6)
    for name in ("tracking.png", "path3d.png", "errors.png", "sto.png", "report.md"):
        assert (out / name).stat().st_size > 0


def _mavproxy(port: int, cwd, tlog):
    import shutil
    import subprocess
    import sys

    exe = shutil.which("mavproxy.py")
    cmd = ([exe] if exe else [sys.executable, "-m", "MAVProxy.mavproxy"]) + [
        f"--master=udpin:127.0.0.1:{port}", "--non-interactive", f"--logfile={tlog}",
        "--streamrate=-1", "--cmd=set param_ftp 0", "--state-basedir", str(cwd)]
    return subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, text=True)


def _wait_line(proc, needle: str, timeout_s: float) -> list[str]:
    import select
    import time

    lines, end = [], time.monotonic() + timeout_s
    while time.monotonic() < end:
        r, _, _ = select.select([proc.stdout], [], [], 0.2)
        if r:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            if needle in line:
                return lines
    raise AssertionError(f"MAVProxy did not print {needle!r}: {''.join(lines)[-2000:]}")


def _stop(proc) -> None:
    stop_process(proc)


@pytest.mark.sitl
def test_report_reads_a_tlog_written_by_mavproxy(sitl_flight, tmp_path):
    from vehicle.launch import free_udp_port

    port = free_udp_port()  # MAVProxy's udpin needs a number
    mp_tlog = tmp_path / "mavproxy.tlog"
    proc = _mavproxy(port, tmp_path, mp_tlog)
    try:
        _wait_line(proc, "Waiting for heartbeat", 60.0)
        # real time, so MAVProxy's wall-clock streams sample the flight evenly
        flight = sitl_flight(duration_s=6.0, keep_vehicle=True,
                             vehicle_args=("--clock", "realtime",
                                           "--gcs-target", f"127.0.0.1:{port}"))
        _wait_line(proc, "Detected vehicle", 20.0)
        flight.vehicle.stop()
    finally:
        _stop(proc)
    fl = load_flight(mp_tlog)
    assert fl.sysid == 1 and fl.pos.shape[0] > 60 and fl.counts.get("HEARTBEAT", 0) >= 3
    own = load_flight(flight.tlog)
    # every sample MAVProxy logged is the vehicle's own sample of that step, bit for bit
    for t_mp, t_own, a_mp, a_own in ((fl.pos_t_s, own.pos_t_s, fl.pos, own.pos),
                                     (fl.att_t_s, own.att_t_s, fl.att, own.att)):
        idx = np.searchsorted(t_own, t_mp)
        assert np.all(t_own[idx] == t_mp)
        np.testing.assert_array_equal(a_mp, a_own[idx])
    # with the controller's time origin, MAVProxy's sparser samples give close metrics
    s = flight.summary
    an = report.analyse(fl, Trajectory("helix"), t0=str(s["start_ms"] / 1000),
                        duration_s=s["duration_s"])
    ref = report.analyse(own, Trajectory("helix"), duration_s=s["duration_s"])
    for ch in ("psi", "x", "y", "z"):  # 30 Hz vs 250 Hz samples of the same flight
        assert an.metrics[ch]["iae"] == pytest.approx(ref.metrics[ch]["iae"], rel=0.05), ch
    assert an.attitude_reference.startswith("flatness")  # no controller data via MAVProxy
    auto = report.analyse(fl, Trajectory("helix"))  # origin from the logged setpoint stream
    assert auto.t0_source in ("first setpoint", "arming")
    assert s["start_ms"] / 1000 <= auto.t0_boot_s


def _no_controller_tlog(path):
    """A GCS arms the vehicle, nothing controls it: failsafe at 1 s lands with its own thrust."""
    mav = m2.MAVLink(None, srcSystem=1, srcComponent=1)
    wall = 1.75e9
    with TlogWriter(path) as w:
        for k in range(300):
            tb = k * 0.01
            armed = 0.5 <= tb < 2.8
            status = (m2.MAV_STATE_STANDBY if not armed else
                      m2.MAV_STATE_CRITICAL if tb >= 1.5 else m2.MAV_STATE_ACTIVE)
            ms = int(round(tb * 1000))
            w.write_message(_packed(mav, mav.attitude_encode(ms, 0, 0, 0, 0, 0, 0)), wall + tb)
            w.write_message(_packed(mav, mav.local_position_ned_encode(ms, 0, 0, 0, 0, 0, 0)),
                            wall + tb)
            if k % 10 == 0:
                w.write_message(_packed(mav, mav.heartbeat_encode(
                    m2.MAV_TYPE_QUADROTOR, 12, m2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0, 0,
                    status)), wall + tb)
            thrust = 0.4 if status == m2.MAV_STATE_CRITICAL else 0.0
            w.write_message(_packed(mav, mav.actuator_control_target_encode(
                ms * 1000, 0, [0.0, 0.0, 0.0, thrust, 0.0, 0.0, 0.0, 0.0])), wall + tb)


def test_a_log_without_controller_setpoints_is_said_plainly_and_exits_4(tmp_path, capsys):
    path = tmp_path / "nc.tlog"
    _no_controller_tlog(path)
    fl = load_flight(path)
    assert fl.act[:, 3].max() > 0 and fl.first_setpoint_time_s() is None  # failsafe thrust only
    assert gcs_main(["report", str(path), "--out", str(tmp_path / "r")]) == 4
    err = capsys.readouterr().err
    assert "nc.tlog: this log holds no controller setpoints" in err and "--t0 arm" in err
    assert not (tmp_path / "r").exists()
    # asked explicitly, it compares from the arming and notes the missing controller
    assert gcs_main(["report", str(path), "--t0", "arm", "--out", str(tmp_path / "r")]) == 0
    assert "holds no controller setpoints" in capsys.readouterr().err


@pytest.mark.sitl
def test_a_real_vehicle_flown_by_its_own_autopilot_has_no_controller_setpoints(
        sitl_vehicle, tmp_path, capsys):
    """A GCS arms and takes off (AUTO.TAKEOFF): the vehicle's own thrust, no controller's."""
    v = sitl_vehicle("--clock", "realtime")
    rec = v.gcs
    rec.wait_for("HEARTBEAT", timeout_s=20.0)
    rec.send(m2.MAVLink_command_long_message(v.sysid, 1, m2.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                             1, 0, 0, 0, 0, 0, 0))
    rec.wait_for("HEARTBEAT", lambda m: m.base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED,
                 timeout_s=20.0)
    rec.send(m2.MAVLink_command_long_message(v.sysid, 1, m2.MAV_CMD_NAV_TAKEOFF, 0,
                                             0, 0, 0, math.nan, math.nan, math.nan, 2.0))
    thrust = rec.wait_for("ACTUATOR_CONTROL_TARGET", lambda m: m.controls[3] > 0,
                          timeout_s=20.0)
    assert thrust is not None
    rec.wait_for("HEARTBEAT", lambda m: (m.custom_mode >> 16) & 0xFF == 4, timeout_s=5.0)
    # a HEARTBEAT after the first thrust (in the recorder's arrival order), however late
    first = next(i for i, m in enumerate(rec.messages) if m is thrust)
    deadline = time.monotonic() + 10.0
    while not any(m.get_type() == "HEARTBEAT" for m in rec.messages[first:]) and \
            time.monotonic() < deadline:
        time.sleep(0.05)
    path = rec.tlog.path
    v.stop()
    fl = load_flight(path)
    assert fl.act[:, 3].max() > 0 and fl.first_setpoint_time_s() is None
    assert gcs_main(["report", str(path), "--out", str(tmp_path / "r")]) == 4
    assert "no controller setpoints" in capsys.readouterr().err
