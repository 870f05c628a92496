"""`quadsto-sitl sweep` on the local pool: the table, the report, replay, resume, the folder rules."""

import json
import os
import signal
import subprocess
import sys
import time

import pandas as pd
import polars as pl
import pytest
from sweep_support import REPO, cli, env, replay, same_table, table, write_spec

from quadsto_sitl.cli import main
from quadsto_sitl.procs import stop_process

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The 12-run sweep on 2 local workers, and its spec."""
    d = tmp_path_factory.mktemp("sweep")
    spec = write_spec(d)
    out = d / "two"
    p = cli("sweep", spec, "--out", out, "--workers", 2, "--json")
    assert p.returncode == 0, p.stderr
    return spec, out, json.loads(p.stdout)


def test_table_summary_report_and_figures(reference):
    spec, out, summary = reference
    t = table(out)
    assert t.column("run").to_pylist() == list(range(12))
    for col in ("sample", "seed", "plant.mass_kg", "plant.ixx_kgm2", "controller.kind",
                "disturbance.frequency_hz", "iae_x", "rms_settled_z", "max_abs_err_psi",
                "position_rms_settled_m", "saturation_frac", "diverged", "success", "wall_s"):
        assert col in t.column_names, col
    assert pd.read_parquet(out / "runs.parquet").shape[0] == 12
    df = pl.read_parquet(out / "runs.parquet")
    ok = (df["position_rms_settled_m"] <= 0.05) & ~df["diverged"]
    assert df["success"].to_list() == ok.to_list()
    assert summary["runs"] == 12 and summary["successes"] == int(ok.sum())
    assert [g["point"]["controller.kind"] for g in summary["by_grid_point"]] == ["bsmc", "stc"]
    assert len(summary["worst"]) == 10 and summary["runs_per_s"] > 0
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["spec_hash"] == summary["spec_hash"]
    md = (out / "report.md").read_text()
    assert "quadsto-sitl simulate --scenario case3" in md and "## Per grid point" in md
    for f in ("distributions.png", "success_vs_parameters.png"):
        assert (out / f).stat().st_size > 10_000 and f in md


def test_replay_command_gives_the_same_metrics(reference):
    spec, out, summary = reference
    rows = {r["run"]: r for r in pl.read_parquet(out / "runs.parquet").to_dicts()}
    for w in summary["worst"][:2]:
        got = replay(w["replay"])
        row = rows[w["run"]]
        assert got["sweep_metrics"] == {k: row[k] for k in got["sweep_metrics"]}
        # simulate's own metrics (plant apart from the model: the same kernel, with logs)
        for s, m in got["metrics"].items():
            assert (m["ise"], m["iae"], m["rms"], m["rms_settled"]) == (
                row[f"ise_{s}"], row[f"iae_{s}"], row[f"rms_{s}"], row[f"rms_settled_{s}"])


def test_one_worker_gives_the_same_table(reference, tmp_path):
    spec, out, _ = reference
    assert main(["sweep", str(spec), "--out", str(tmp_path / "one"), "--workers", "1"]) == 0
    assert same_table(table(out), table(tmp_path / "one"))


def test_killed_sweep_resumes_to_the_same_table(tmp_path):
    # 20 s flights (40,000 steps): slow enough that the kill lands mid-sweep
    spec1 = write_spec(tmp_path, chunk=1, duration=20.0, name="spec.toml")  # 12 chunks
    out = tmp_path / "uninterrupted"
    p = cli("sweep", write_spec(tmp_path, chunk=4, duration=20.0, name="whole.toml"), "--out", out)
    assert p.returncode == 0, p.stderr
    target = tmp_path / "resumed"
    proc = subprocess.Popen([sys.executable, "-m", "quadsto_sitl.cli", "sweep", str(spec1),
                             "--out", str(target), "--workers", "1"], env=env(), cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and len(list((target / "chunks").glob("[0-9]*.parquet"))
                                                  if (target / "chunks").exists() else []) < 3:
            time.sleep(0.01)
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its pool, mid-run
        proc.wait(10)
    finally:
        stop_process(proc)
    # whole chunks only: the killed writer may leave its hidden .NNNNN.*.tmp.parquet
    n_done = len(list((target / "chunks").glob("[0-9]*.parquet")))
    assert 3 <= n_done < 12 and not (target / "runs.parquet").exists()
    p = cli("sweep", spec1, "--out", target)
    assert p.returncode == 2 and "already holds this sweep; use --resume" in p.stderr
    p = cli("sweep", spec1, "--out", target, "--resume", "--workers", 1, "--json")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["runs_run_now"] == 12 - n_done
    assert same_table(table(out), table(target))
    # the resume removed the killed writer's temporaries (and only those: every name is a chunk)
    assert sorted(p.name for p in (target / "chunks").iterdir()) == \
        [f"{c:05d}.parquet" for c in range(12)]
    p = cli("sweep", spec1, "--out", target, "--resume", "--json")  # nothing left: same table
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert s["runs_run_now"] == 0 and s["runs_per_s"] is None and s["runs"] == 12
    assert "nothing left to run" in (target / "report.md").read_text()
    assert same_table(table(out), table(target))


def test_folder_of_another_sweep_or_other_files_is_refused_untouched(reference, tmp_path, capsys):
    spec, out, _ = reference
    other = write_spec(tmp_path, runs=4, name="other.toml")
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    for extra in ([], ["--resume"]):
        assert main(["sweep", str(other), "--out", str(out), *extra]) == 2
        assert "holds another sweep" in capsys.readouterr().err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    assert main(["sweep", str(other), "--out", str(foreign)]) == 2
    assert "not empty and holds no sweep" in capsys.readouterr().err
    assert [p.name for p in foreign.iterdir()] == ["notes.txt"]


CASCADE_SPEC = """
[sweep]
name = "cascade"
base = "case3"
engine = "cascade"
runs = 4
seed = 2
[set]
"sim.dt" = 0.00025
"sim.control_every" = 4
"sim.duration_s" = 6.0
"observer.kind" = "implicit"
[vary."plant.mass_kg"]
dist = "uniform"
low = -0.2
high = 0.2
relative = true
[vary."sensor.noise_position_m"]
grid = [0.0, 0.0005]
[success]
position_rms_settled_m = { max = 0.05 }
saturation_frac = { max = 0.01 }
"""


def test_cascade_sweep_and_its_replay(tmp_path):
    spec = write_spec(tmp_path, text=CASCADE_SPEC)
    p = cli("sweep", spec, "--out", tmp_path / "c", "--workers", 2, "--json")
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert s["engine"] == "cascade" and s["runs"] == 4
    rows = pl.read_parquet(tmp_path / "c" / "runs.parquet").to_dicts()
    w = s["worst"][0]
    assert "--engine cascade" in w["replay"] and "sensor.seed=" in w["replay"]
    got = replay(w["replay"])["sweep_metrics"]
    assert got == {k: rows[w["run"]][k] for k in got}
