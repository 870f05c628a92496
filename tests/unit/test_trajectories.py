"""Trajectories: analytic derivatives against central finite differences."""

import numpy as np
import pytest

from quadsto_sitl.trajectories import Trajectory, figure8, helix, hover


@pytest.mark.parametrize("traj", [helix(), figure8(), hover((1.0, 2.0, 3.0))])
def test_derivatives_match_finite_differences(traj):
    h = 1e-5
    for t in (0.0, 0.7, 3.3, 11.0):
        r, dr, ddr = traj.evaluate(t)
        rp, drp, _ = traj.evaluate(t + h)
        rm, drm, _ = traj.evaluate(t - h)
        np.testing.assert_allclose(dr, (rp - rm) / (2 * h), atol=1e-7)
        np.testing.assert_allclose(ddr, (drp - drm) / (2 * h), atol=1e-7)


def test_helix_is_the_papers():
    r, dr, _ = helix().evaluate(2.0)
    np.testing.assert_allclose(r, [0.1 * np.sin(0.8), 0.05 * np.cos(0.8), np.pi / 6 * np.sin(1.2),
                                   np.sin(2.0), np.cos(2.0), 0.2], atol=1e-15)
    assert dr[5] == pytest.approx(0.1)


def test_hover_holds_its_point():
    r, dr, ddr = hover((1.0, -2.0, 3.0)).evaluate(5.0)
    np.testing.assert_allclose(r, [0, 0, 0, 1, -2, 3])
    assert not dr.any() and not ddr.any()


def test_unknown_kind_rejected():
    with pytest.raises(ValueError, match="unknown trajectory kind"):
        Trajectory("spiral")
