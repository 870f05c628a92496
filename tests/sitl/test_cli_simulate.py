"""`quadsto-sitl simulate` and `paper`: JSON output, overrides, clear errors for bad input."""

import json
import subprocess
import sys

import pytest

from quadsto_sitl.cli import main
from quadsto_sitl.disturbances import case3_document


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "quadsto_sitl.cli", *args], capture_output=True,
                          text=True, timeout=120)


def test_simulate_json_has_config_metrics_and_timing(capsys):
    assert main(["simulate", "--scenario", "case2", "--set", "sim.duration_s=2", "--set",
                 "observer.lam=[16, 16, 16, 12, 12, 12]", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["scenario"]["sim"]["duration_s"] == 2.0
    assert doc["scenario"]["observer"]["lam"] == [16, 16, 16, 12, 12, 12]
    assert set(doc["metrics"]) == {"phi", "theta", "psi", "x", "y", "z"}
    assert set(doc["metrics"]["x"]) == {"ise", "iae", "rms", "rms_settled"}
    assert doc["steps"] == 20000 and doc["loop_wall_s"] > 0


def test_simulate_disturbance_file_and_out_dir(tmp_path, capsys):
    f = tmp_path / "d.json"
    f.write_text(json.dumps(case3_document(amplitudes=0.3)))
    out = tmp_path / "run"
    assert main(["simulate", "--scenario", "case2", "--set", "sim.duration_s=2", "--disturbance", str(f),
                 "--json", "--out", str(out)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["scenario"]["disturbance"]["document"]["disturbances"][0]["amplitude"] == 0.3
    assert {p.name for p in out.iterdir()} >= {"run.json", "trajectories.npz", "tracking.png",
                                                 "path3d.png", "errors.png", "sto.png"}


@pytest.mark.parametrize("args, message", [
    (["--scenario", "case9"], "unknown scenario 'case9'"),
    (["--set", "sim.nope=1"], "unknown key(s) nope"),
    (["--set", "bogus.dt=1"], "unknown section 'bogus'"),
    (["--set", "sim.dt"], "expected section.key=value"),
    (["--set", "sim.dt=-1"], "sim.dt must be"),
    (["--set", "sim.integrator='leapfrog'"], "sim.integrator must be one of"),
    (["--set", "observer.lam=[1, 2]"], "observer.lam must be a number or a list of six"),
    (["--set", "controller.kind='pid'"], "controller.kind must be one of"),
    (["--scenario", "/nonexistent/x.toml"], "no such file"),
    (["--disturbance", "/nonexistent/d.json"], "disturbance"),
])
def test_bad_input_one_line_no_traceback(args, message):
    p = run_cli("simulate", *args)
    assert p.returncode == 2
    assert message in p.stderr
    assert "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_bad_toml_and_bad_disturbance_document(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[sim\n")
    p = run_cli("simulate", "--scenario", str(bad))
    assert p.returncode == 2 and "not valid TOML" in p.stderr
    d = tmp_path / "d.json"
    d.write_text('{"version": 1, "disturbances": [{"type": "laser"}]}')
    p = run_cli("simulate", "--disturbance", str(d))
    assert p.returncode == 2 and "Traceback" not in p.stderr and "laser" in p.stderr


def test_paper_json():
    p = run_cli("paper", "--json")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert set(doc["tables"]) == {"case1", "case2", "case3"}
    assert doc["tables"]["case1"][4]["state"] == "y"
    # Table 4b: passive vs each compensator on case 3 and the strong suite
    rows = {(r["disturbance"], r["compensation"]): r for r in doc["compensation"]}
    assert {c for _, c in rows} == {"none", "sto", "eso"} and ("case3", "none") in rows
    assert min(rows[("strong_sinusoid", "eso")]["rms_settled_gain"].values()) >= 10.0
    assert all(v == 1.0 for v in rows[("gust", "none")]["rms_settled_gain"].values())


def test_paper_set_applies_to_every_case_and_compensation_off_keeps_table2():
    from quadsto_sitl import paper

    base = paper.run_all(("case1", "case3"))
    off = paper.run_all(("case1", "case3"), ["controller.compensation=none"])
    on = paper.run_all(("case1", "case3"), ["controller.compensation=sto"])
    for c in ("case1", "case3"):
        assert paper.comparison_rows(c, off[c][1]) == paper.comparison_rows(c, base[c][1])
        assert on[c][0].controller.compensation == "sto"
    assert on["case3"][1].iae.tolist() != base["case3"][1].iae.tolist()
    bad = run_cli("paper", "--set", "controller.compensation=magic")
    assert bad.returncode == 2 and "none, sto, eso" in bad.stderr
