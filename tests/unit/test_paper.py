"""The paper reproduction is pinned: Table 2 to 0.5 %, Tables 3-4 IAE within 15 %."""

import numpy as np
import pytest

from quadsto_sitl import paper
from quadsto_sitl.model import STATE_NAMES


@pytest.fixture(scope="module")
def results():
    return paper.run_all()


def test_table2_reproduced_to_half_a_percent(results):
    for row in paper.comparison_rows("case1", results["case1"][1]):
        for key in ("ise", "iae"):
            ours, pub = row[key], row[f"{key}_paper"]
            if pub < 1e-4:  # printed as 0.000000 or 0.000011: compare absolutely
                assert abs(ours - pub) <= 2e-6, row
            else:
                assert abs(ours - pub) <= 0.005 * pub, row


@pytest.mark.parametrize("case", ["case2", "case3"])
def test_tables_3_and_4_iae_within_15_percent(results, case):
    for row in paper.comparison_rows(case, results[case][1]):
        assert abs(row["iae_rel"]) <= 0.15, row


def test_observer_cases_are_worse_than_full_state_in_attitude(results):
    # The paper's qualitative finding: the STO costs accuracy in the angles, case 3 more.
    iae = {c: results[c][1].iae for c in ("case1", "case2", "case3")}
    assert np.all(iae["case2"][:3] > iae["case1"][:3])
    assert np.all(iae["case3"][:3] > iae["case2"][:3])


def test_stc_comparison_is_measured_not_assumed(results):
    cmp_ = paper.stc_comparison(results)
    for key in ("settling_s", "iae_0_3s", "iae_5_15s", "iae_total"):
        assert set(cmp_[key]["bsmc_sto"]) == set(STATE_NAMES)
        assert set(cmp_[key]["stc"]) == set(STATE_NAMES)
    # the two controllers really differ
    assert cmp_["iae_total"]["bsmc_sto"]["x"] != cmp_["iae_total"]["stc"]["x"]
    report = paper.markdown_report(results)
    assert "Table 2" in report and "STC" in report and "settles first" in report


def test_figures_written(results, tmp_path):
    made = paper.write_figures(results, tmp_path)
    names = {p.name for p in made}
    assert {"fig02_case1_tracking.png", "fig05_case2_sto.png", "fig16_bsmc_vs_stc_errors.png"} <= names
    assert len(made) == 15
    for p in made:
        assert p.stat().st_size > 10_000
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
