"""Figures of a flight: tracking per state, 3-D path, errors, observer estimates, comparisons.

Every function takes plain arrays (time, states, references...) so the offline paper report,
the demo and `quadsto-gcs report` (from a tlog) draw the same figures. Matplotlib's Agg backend
writes PNG files; nothing is shown on screen. Each file is written through
quadsto_sitl.safe_output (under a temporary name, renamed when complete): a figure never
replaces an existing file, and a failed one leaves nothing behind. Commands draw them into a
folder of their own (safe_output.atomic_dir), which --out then becomes.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .safe_output import atomic_path  # noqa: E402

LABELS = (r"$\phi$ [rad]", r"$\theta$ [rad]", r"$\psi$ [rad]", "x [m]", "y [m]", "z [m]")
RATE_LABELS = (r"$\dot\phi$ [rad/s]", r"$\dot\theta$ [rad/s]", r"$\dot\psi$ [rad/s]",
               r"$\dot x$ [m/s]", r"$\dot y$ [m/s]", r"$\dot z$ [m/s]")


def _grid(title: str):
    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    fig.suptitle(title)
    return fig, axes.T.ravel()  # column 1: attitude, column 2: position


def _finish(fig, axes, path, legend_loc: str = "best") -> Path:
    """Time labels under both columns, the legend on the first panel, then save."""
    axes[2].set_xlabel("t [s]")
    axes[5].set_xlabel("t [s]")
    axes[0].legend(loc=legend_loc, fontsize=8)
    return _save(fig, Path(path))


def _save(fig, path: Path) -> Path:
    try:
        fig.tight_layout()
        with atomic_path(path, what="figure") as tmp:
            fig.savefig(tmp, dpi=110, format=path.suffix.lstrip(".") or "png")
    finally:
        plt.close(fig)
    return path


def tracking(path, t, q, r, title="Tracking", series=None) -> Path:
    """Per-state reference vs actual. q, r: (n, 6); series: extra {label: (t, q)} to overlay."""
    fig, axes = _grid(title)
    for j, ax in enumerate(axes):
        ax.plot(t, r[:, j], "k--", lw=1.2, label="reference")
        ax.plot(t, q[:, j], lw=1.2, label="actual" if not series else "BSMC-STO")
        for name, (ts, qs) in (series or {}).items():
            ax.plot(ts, qs[:, j], lw=1.0, label=name)
        ax.set_ylabel(LABELS[j])
        ax.grid(alpha=0.3)
    return _finish(fig, axes, path)


def errors(path, t, err, title="Tracking errors", series=None) -> Path:
    """Per-state tracking error e = r - q; series: extra {label: (t, err)} to overlay."""
    fig, axes = _grid(title)
    for j, ax in enumerate(axes):
        ax.plot(t, err[:, j], lw=1.2, label="BSMC-STO" if series else "error")
        for name, (ts, es) in (series or {}).items():
            ax.plot(ts, es[:, j], lw=1.0, label=name)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylabel("e " + LABELS[j])
        ax.grid(alpha=0.3)
    axes[2].set_xlabel("t [s]")
    axes[5].set_xlabel("t [s]")
    if series:
        axes[0].legend(loc="best", fontsize=8)
    return _save(fig, Path(path))


def path3d(path, pos, ref, title="3-D path", series=None) -> Path:
    """3-D path (paper frame, z up) against the reference; series: extra {label: pos}."""
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    ax.plot(ref[:, 0], ref[:, 1], ref[:, 2], "k--", lw=1.2, label="reference")
    ax.plot(pos[:, 0], pos[:, 1], pos[:, 2], lw=1.5, label="actual" if not series else "BSMC-STO")
    for name, p in (series or {}).items():
        ax.plot(p[:, 0], p[:, 1], p[:, 2], lw=1.2, label=name)
    ax.scatter([pos[0, 0]], [pos[0, 1]], [pos[0, 2]], color="g", s=20, label="start")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m] (up)")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    return _save(fig, Path(path))


def estimates(path, t, v_true, v_hat, title="STO velocity estimates") -> Path:
    """Observer velocity estimates against the true velocities.

    The estimation error (estimate - truth) is drawn on a right-hand axis, in grey: where the
    estimate sits on the truth, the curves alone would hide it.
    """
    fig, axes = _grid(title)
    for j, ax in enumerate(axes):
        ax.plot(t, v_true[:, j], "k-", lw=1.2, label="true")
        ax.plot(t, v_hat[:, j], "r--", lw=1.0, label="STO estimate")
        ax.set_ylabel(RATE_LABELS[j])
        ax.grid(alpha=0.3)
        err_ax = ax.twinx()
        err = v_hat[:, j] - v_true[:, j]
        err_ax.plot(t, err, color="0.6", lw=0.7, label="error (right axis)")
        # Scale the error axis to the settled part: the initial transient would flatten it.
        tail = np.abs(err[t >= t[0] + 0.1 * (t[-1] - t[0])]) if len(t) > 1 else np.abs(err)
        lim = 1.5 * float(np.max(tail)) if tail.size and np.max(tail) > 0 else 0.0
        if np.isfinite(lim) and lim > 0:
            err_ax.set_ylim(-lim, lim)
        err_ax.tick_params(axis="y", labelsize=7, colors="0.45")
        if j == 0:
            err_ax.legend(loc="lower right", fontsize=8)
    axes[2].set_xlabel("t [s]")
    axes[5].set_xlabel("t [s]")
    axes[0].legend(loc="upper right", fontsize=8)
    return _save(fig, Path(path))


ACC_LABELS = (r"$d_\phi$ [rad/s$^2$]", r"$d_\theta$ [rad/s$^2$]", r"$d_\psi$ [rad/s$^2$]",
              r"$d_x$ [m/s$^2$]", r"$d_y$ [m/s$^2$]", r"$d_z$ [m/s$^2$]")


def disturbance_estimates(path, t, d_true, d_hat, title="Disturbance and its estimate",
                          series=None, label="estimate") -> Path:
    """The disturbance d per channel against the compensator's estimate d_hat (n, 6 each).

    series: extra {label: (t, d_hat)} to overlay (a second compensator).
    """
    fig, axes = _grid(title)
    for j, ax in enumerate(axes):
        ax.plot(t, d_true[:, j], "k-", lw=1.2, label="d (applied)")
        ax.plot(t, d_hat[:, j], "r--", lw=1.0, label=label)
        for (name, (ts, dh)), style in zip((series or {}).items(), ("b:", "g-.", "m:")):
            ax.plot(ts, dh[:, j], style, lw=1.0, label=name)
        ax.set_ylabel(ACC_LABELS[j])
        ax.grid(alpha=0.3)
    return _finish(fig, axes, path, "upper right")


def compare_errors(path, runs: dict, title="Tracking errors by case") -> Path:
    """Overlay the errors of several runs: {label: (t, err)}."""
    fig, axes = _grid(title)
    for label, (t, err) in runs.items():
        for j, ax in enumerate(axes):
            ax.plot(t, err[:, j], lw=1.0, label=label)
    for j, ax in enumerate(axes):
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylabel("e " + LABELS[j])
        ax.grid(alpha=0.3)
    axes[2].set_xlabel("t [s]")
    axes[5].set_xlabel("t [s]")
    axes[0].legend(loc="best", fontsize=8)
    return _save(fig, Path(path))


def split_state(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Paper-order state (n, 12) -> measured q (n, 6) and rates v (n, 6)."""
    return x[:, 0::2], x[:, 1::2]
