"""Sweep specs: validation (one line, exit 2, nothing written), sampling, seeds, pairing."""

import math

import numpy as np
import pytest
from sweep_support import SMALL_SPEC, cli, write_spec

from quadsto_sitl.cli import main
from quadsto_sitl.params import ConfigError
from quadsto_sitl.sweep.sampling import plan
from quadsto_sitl.sweep.spec import load_spec


def _spec(tmp_path, body: str):
    return write_spec(tmp_path, text=body)


GOOD_HEAD = '[sweep]\nbase = "case2"\nruns = 4\nseed = 1\n'


@pytest.mark.parametrize("body, message", [
    ('[sweep]\nbase = "case2"\nruns = 4\nsed = 1\n', "unknown key(s) sed; known: name, description, base"),
    (GOOD_HEAD + '[vary."plant.mass_kg"]\ndist = "uniform"\nlow = 2.0\nhigh = 1.0\n', "low 2 > high 1"),
    (GOOD_HEAD + '[vary."plant.mass_kg"]\ndist = "gamma"\nlow = 1.0\nhigh = 2.0\n', "dist must be one of"),
    (GOOD_HEAD + '[vary."plant.mass_kg"]\ndist = "log-uniform"\nlow = 0.0\nhigh = 2.0\n', "log-uniform needs low > 0"),
    (GOOD_HEAD + '[vary."plant.mass_kg"]\ndist = "normal"\nmean = 1.0\n', "normal needs std"),
    (GOOD_HEAD + '[vary."plant.mass_kg"]\ndist = "uniform"\nlow = 1.0\nhigh = 2.0\nsigma = 1\n', "unknown key(s) sigma"),
    (GOOD_HEAD + '[vary."bogus.mass_kg"]\ngrid = [1.0]\n', "unknown section in 'bogus.mass_kg'"),
    (GOOD_HEAD + '[vary."plant.mass"]\ngrid = [1.0, 2.0]\n', "unknown key(s) in [plant]: mass; known: mass_kg"),
    (GOOD_HEAD + '[vary."controller.kind"]\ngrid = ["bsmc", "pid"]\n', "controller.kind must be one of"),
    (GOOD_HEAD + '[vary."controller.kind"]\ngrid = ["bsmc", "stc", "bsmc"]\n', "grid has repeated values"),
    (GOOD_HEAD + '[vary."controller.kind"]\ngrid = ["bsmc", "stc", "stc2"]\n', "not a multiple of the 3 grid points"),
    (GOOD_HEAD + '[vary."controller.kind"]\ngrid = ["bsmc", "stc"]\nrelative = true\n', "must be a finite number"),
    ('[sweep]\nbase = "case2"\nruns = 0\n', "runs must be an integer >= 1, got 0"),
    ('[sweep]\nbase = "case2"\nruns = -5\n', "runs must be an integer >= 1, got -5"),
    ('[sweep]\nbase = "case9"\nruns = 2\n', "unknown base scenario 'case9'"),
    ('[sweep]\nbase = "case2"\nruns = 2\nengine = "px4"\n', "engine must be one of paper, cascade"),
    (GOOD_HEAD + '[success]\nposition_rms = { max = 0.1 }\n', "unknown metric 'position_rms'; known: ise_phi"),
    (GOOD_HEAD + '[success]\nrms_x = { below = 0.1 }\n', "must be a table with max and/or min"),
    (GOOD_HEAD + '[set]\n"sim.dt" = -1.0\n', "sim.dt must be"),
    (GOOD_HEAD + '[set]\n"plant.mass_kg" = 1.0\n[vary."plant.mass_kg"]\ngrid = [1.0, 2.0]\n', "both fixed in [set] and varied"),
    (GOOD_HEAD + '[vary."disturbance.amplitude"]\ngrid = [1.0, 2.0]\n', "has no entry with 'amplitude'"),
    (GOOD_HEAD + '[vary."plant.mass_kg"]\ndist = "normal"\nmean = -0.9\nstd = 0.5\nrelative = true\n', "plant.mass_kg must be a finite number > 0"),
    ('[sweep]\nbase = "case2"\nruns = 2\n[extra]\n', "unknown table(s) extra"),
    ("[sweep\n", "not valid TOML"),
])
def test_bad_spec_one_line_exit_2_nothing_written(tmp_path, capsys, body, message):
    spec = _spec(tmp_path, body)
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_bad_input_from_the_shell_has_no_traceback(tmp_path):
    spec = _spec(tmp_path, '[sweep]\nbase = "case2"\nruns = 0\n')
    p = cli("sweep", spec, "--out", tmp_path / "o")
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert p.stderr.strip().splitlines() == [
        f"quadsto-sitl sweep: error: {spec} [sweep] runs must be an integer >= 1, got 0"]
    p = cli("sweep", write_spec(tmp_path, runs=2, name="ok.toml"), "--dask", "127.0.0.1:8786")
    assert p.returncode == 2 and "expected tcp://HOST:PORT" in p.stderr
    p = cli("sweep", tmp_path / "ok.toml", "--workers", "0")
    assert p.returncode == 2 and "--workers must be >= 1" in p.stderr


def test_plan_is_a_function_of_the_spec_and_the_run_index(tmp_path):
    a = plan(load_spec(write_spec(tmp_path, runs=12)))
    b = plan(load_spec(write_spec(tmp_path, runs=24, name="b.toml")))
    assert a == b[:12]
    assert len({p.seed for p in b}) == 12  # one seed per sample, 12 samples of 2 grid points
    for p in a:
        assert p.sample == p.run // 2
        vals = dict(p.values)
        assert vals["controller.kind"] == ("bsmc", "stc")[p.run % 2]
        assert 1.4 * 0.7 <= vals["plant.mass_kg"] <= 1.4 * 1.3
        assert 0.0116 * 0.5 <= vals["plant.ixx_kgm2"] <= 0.0116 * 1.5
        assert 0.1 <= vals["disturbance.frequency_hz"] <= 5.0
        assert f"plant.mass_kg={vals['plant.mass_kg']!r}" in p.overrides
    # paired: the two controllers of a sample see the same plant and disturbance
    for p, q in zip(a[0::2], a[1::2]):
        assert p.seed == q.seed and p.values[1:] == q.values[1:]
    c = plan(load_spec(write_spec(tmp_path, text=SMALL_SPEC.replace("seed = 11", "seed = 12")
                                  .format(runs=12, chunk=2, duration=2.0), name="c.toml")))
    assert [p.values for p in c] != [p.values for p in a]


def test_distributions_cover_their_range(tmp_path):
    body = GOOD_HEAD.replace("runs = 4", "runs = 400") + (
        '[vary."plant.mass_kg"]\ndist = "log-uniform"\nlow = 0.5\nhigh = 2.0\n'
        '[vary."plant.izz_kgm2"]\ndist = "normal"\nmean = 0.03\nstd = 0.005\nclip = [0.02, 0.04]\n'
        '[vary."plant.delay_s"]\ndist = "uniform"\nlow = 0.0\nhigh = 0.01\n')
    runs = plan(load_spec(_spec(tmp_path, body)))
    m = np.array([dict(p.values)["plant.mass_kg"] for p in runs])
    z = np.array([dict(p.values)["plant.izz_kgm2"] for p in runs])
    d = np.array([dict(p.values)["plant.delay_s"] for p in runs])
    assert m.min() >= 0.5 and m.max() <= 2.0 and abs(np.median(np.log(m))) < 0.15
    assert z.min() >= 0.02 and z.max() <= 0.04 and abs(z.mean() - 0.03) < 1e-3
    assert 0.0 <= d.min() and d.max() <= 0.01 and abs(d.mean() - 0.005) < 1e-3


def test_sensor_noise_gets_the_run_seed(tmp_path):
    body = GOOD_HEAD + '[vary."sensor.noise_position_m"]\ngrid = [0.0, 0.001]\n'
    runs = plan(load_spec(_spec(tmp_path, body)))
    for p in runs:
        assert f"sensor.seed={p.seed}" in p.overrides
    with pytest.raises(ConfigError, match="sensor.seed must be an integer"):
        from quadsto_sitl.scenario import load_scenario
        load_scenario("case2", ["sensor.seed=-1"])
    assert math.isfinite(load_spec(_spec(tmp_path, body)).settle_s)


def test_the_readme_study_specs_are_valid():
    from sweep_support import REPO
    for name, runs, grid in (("model_error", 600, 6), ("disturbance", 252, 252)):
        spec = load_spec(REPO / "examples" / "sweeps" / f"{name}.toml")
        assert (spec.runs, spec.grid_size) == (runs, grid)
        assert len(plan(spec)) == runs


def test_simulate_engine_cascade_needs_sweep_metrics(tmp_path, capsys):
    import json

    from quadsto_sitl.disturbances import case3_document
    assert main(["simulate", "--scenario", "case3", "--engine", "cascade"]) == 2
    assert "--engine cascade needs --sweep-metrics" in capsys.readouterr().err
    doc = tmp_path / "d.json"
    doc.write_text(json.dumps(case3_document()))
    assert main(["simulate", "--scenario", "case3", "--sweep-metrics", "10", "--disturbance",
                 str(doc)]) == 2
    assert "takes the disturbance from the scenario" in capsys.readouterr().err
