"""`quadsto-gcs report RUN.tlog`: tracking metrics and figures from any recorded flight.

The tlog may come from the demo, the pytest plugin, MAVProxy or QGroundControl. Telemetry
(ATTITUDE, LOCAL_POSITION_NED, NED/FRD) is converted to the paper frame with
quadsto_sitl.frames, put on the LOCAL_POSITION_NED time base (attitude interpolated when the
two streams run at different rates) and compared with a trajectory whose time origin is the
first applied setpoint with thrust (ACTUATOR_CONTROL_TARGET), the arming, or a given time.

Roll and pitch references: a quadrotor in the physical cascade tracks the roll and pitch its
position loop asks for, not the paper's attitude sinusoids. When the offboard controller's
DEBUG_FLOAT_ARRAY "sto" is in the log (the vehicle records what the daemon sends it:
data[0:6] velocity estimates, [6:12] position estimates, [12:18] tracked references, paper
frame) its roll/pitch references are used and its estimates plotted against the truth;
otherwise roll and pitch are compared with what a perfectly tracking vehicle needs for the
reference acceleration (differential flatness: thrust along ddr + g e3 at the reference yaw).

Time origin: the controller's first SET_ACTUATOR_CONTROL_TARGET with thrust is exact (the
vehicle's own tlog records it); a ground station's tlog (MAVProxy) only has the vehicle's
ACTUATOR_CONTROL_TARGET stream (10 Hz) and HEARTBEAT (1 Hz, wall clock: in lockstep it dates
arming coarsely), so its origin is as late as those streams' periods; `--t0 SECONDS` fixes it.
Applied thrust while the vehicle is disarmed or in failsafe (its landing) is no controller's: a
log with no controller setpoint at all is said so plainly and exits 4 (with --t0 auto|setpoint).

Output: report.md, metrics.json and PNG figures (the same figure functions as the offline
runs, quadsto_sitl.figures) in --out, a folder written whole beside its target and renamed
when complete (quadsto_sitl.safe_output: an existing --out is refused unless --force, an --out
holding the tlog always); --json prints the metrics document. A metric over an empty window
(the position RMS after 5 s of a shorter flight) is null with its reason, never NaN.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from quadsto_sitl import figures, frames, jsonout
from quadsto_sitl.metrics import position_rms_m, tracking_metrics
from quadsto_sitl.safe_output import OutputError, atomic_dir, sigterm_as_exit, write_text
from quadsto_sitl.model import STATE_NAMES
from quadsto_sitl.trajectories import KINDS, Trajectory, by_name

from .tlog import Flight, TlogError, load_flight

__all__ = ["FlightAnalysis", "analyse", "write_report", "add_arguments", "run"]

G_MPS2 = 9.81
EXIT_OK, EXIT_BAD_INPUT, EXIT_NO_SETPOINTS = 0, 2, 4
STO_ARRAY_NAME = "sto"  # offboard daemon: [0:6] v_hat, [6:12] z1_hat, [12:18] references
STO_VHAT = slice(0, 6)
POSITION_RMS_FROM_S = 5.0  # the position RMS is over t >= this (the transient excluded)


@dataclass(frozen=True)
class FlightAnalysis:
    """A flight in the paper frame against its reference, times relative to the origin."""

    t_s: np.ndarray            # (n,) s since the time origin
    q: np.ndarray              # (n, 6) phi theta psi x y z
    v: np.ndarray              # (n, 6) their rates (Euler rates from body rates)
    r: np.ndarray              # (n, 6) reference
    vhat: np.ndarray | None    # (n, 6) observer estimates when the controller published them
    t0_boot_s: float
    t0_source: str
    attitude_reference: str
    trajectory: str
    metrics: dict
    position_rms_m: float | None  # None: no sample at t >= POSITION_RMS_FROM_S
    flight: Flight

    def document(self) -> dict:
        st = self.flight.stats
        return {"trajectory": self.trajectory, "sysid": self.flight.sysid,
                "t0_boot_s": self.t0_boot_s, "t0_source": self.t0_source,
                "attitude_reference": self.attitude_reference,
                "samples": int(self.t_s.size),
                "duration_s": float(self.t_s[-1]) if self.t_s.size else 0.0,
                "metrics": self.metrics, "position_rms_m": self.position_rms_m,
                **({} if self.position_rms_m is not None else {
                    "position_rms_note": _RMS_NA}),
                "max_abs_error": {n: float(np.max(np.abs(self.r[:, j] - self.q[:, j])))
                                  for j, n in enumerate(STATE_NAMES)},
                "observer_estimates": self.vhat is not None,
                "messages": dict(sorted(self.flight.counts.items())),
                "tlog": {"frames": st.frames, "unknown_frames": st.unknown,
                         "skipped_bytes": st.skipped_bytes,
                         "truncated_tail_bytes": st.truncated_tail_bytes}}


def _interp(t_new: np.ndarray, t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Column-wise linear interpolation (y: (n, k)); exact where the times coincide."""
    order = np.argsort(t, kind="stable")
    t, y = t[order], y[order]
    return np.column_stack([np.interp(t_new, t, y[:, k]) for k in range(y.shape[1])])


def _paper_states(fl: Flight, t_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """q, v (paper frame) at the LOCAL_POSITION_NED times t_base."""
    att = fl.att.copy()
    att[:, 2] = np.unwrap(att[:, 2])  # yaw continuous before interpolating
    a = _interp(t_base, fl.att_t_s, att)
    # One sample per time: a vehicle sends step k on both links (and may re-send it).
    t_u, first = np.unique(fl.pos_t_s, return_index=True)
    p = fl.pos[first[np.searchsorted(t_u, t_base)]]
    q = np.empty((t_base.size, 6))
    v = np.empty((t_base.size, 6))
    for k in range(t_base.size):
        phi, theta, psi = frames.euler_paper_from_ned(a[k, 0], a[k, 1], a[k, 2])
        rates = frames.body_flu_from_frd(a[k, 3:6])
        q[k, :3] = phi, theta, psi
        v[k, :3] = frames.euler_rates_from_body_rates(phi, theta, *rates)
        q[k, 3:] = frames.vec_paper_from_ned(p[k, :3])
        v[k, 3:] = frames.vec_paper_from_ned(p[k, 3:])
    return q, v


class NoSetpointsError(TlogError):
    """The log holds no controller setpoint: there is no controlled flight to analyse."""


def _time_origin(fl: Flight, t0: str) -> tuple[float, str]:
    if t0 not in ("auto", "setpoint", "arm"):
        return float(t0), "given"
    sp, arm = fl.first_setpoint_time_s(), fl.arm_time_s()
    if t0 in ("auto", "setpoint") and sp is not None:
        return sp, "first setpoint"
    if t0 in ("auto", "setpoint"):
        raise NoSetpointsError(
            f"this log holds no controller setpoints (no SET_ACTUATOR_CONTROL_TARGET, and no "
            f"applied thrust from system {fl.sysid} while armed outside failsafe): no "
            f"controlled flight to compare with a trajectory"
            + ("; give --t0 arm or --t0 SECONDS to compare from there anyway"
               if arm is not None else ""))
    if arm is not None:
        return arm, "arming"
    raise TlogError("no arming in this tlog to use as the time origin; give --t0 SECONDS")


def flat_attitude(ddr_xyz: np.ndarray, psi: float) -> tuple[float, float]:
    """Roll and pitch (paper frame) that point the thrust along ddr + g e3 at yaw psi."""
    a = np.array([ddr_xyz[0], ddr_xyz[1], ddr_xyz[2] + G_MPS2])
    nx, ny, _ = a / np.linalg.norm(a)
    sp, cp = math.sin(psi), math.cos(psi)
    phi = math.asin(max(-1.0, min(1.0, nx * sp - ny * cp)))
    theta = math.asin(max(-1.0, min(1.0, (nx * cp + ny * sp) / math.cos(phi))))
    return phi, theta


def _sto(fl: Flight, t_abs: np.ndarray) -> np.ndarray | None:
    """The controller's "sto" array interpolated to t_abs (None when not in the log)."""
    if STO_ARRAY_NAME not in fl.debug_arrays:
        return None
    ts, vals = fl.debug_arrays[STO_ARRAY_NAME]
    inside = (t_abs >= ts.min()) & (t_abs <= ts.max())
    if ts.size < 2 or not inside.any():
        return None
    out = _interp(t_abs, ts, vals[:, :18])  # held at the ends: the references stay continuous
    out[~inside, STO_VHAT] = np.nan  # estimates are not extrapolated
    return out


def analyse(fl: Flight, trajectory: Trajectory, t0: str = "auto",
            duration_s: float | None = None) -> FlightAnalysis:
    """Align, convert and compare a flight with `trajectory` (see the module docstring)."""
    if fl.att.shape[0] < 2 or fl.pos.shape[0] < 2:
        raise TlogError(f"need ATTITUDE and LOCAL_POSITION_NED from system {fl.sysid}; got "
                        f"{fl.att.shape[0]} and {fl.pos.shape[0]} samples")
    t0_boot, source = _time_origin(fl, t0)
    # Window [t0, end): end = disarming, t0 + duration_s (as the daemon counts) or the log's end.
    t_end = np.nextafter(min(fl.pos_t_s.max(), fl.att_t_s.max()), np.inf)
    disarm = [t for t, armed, _ in fl.armed if not armed and t > t0_boot]
    if disarm:
        t_end = min(t_end, disarm[0])
    if duration_s is not None:
        t_end = min(t_end, t0_boot + duration_s - 1e-9)
    lo = max(t0_boot, fl.att_t_s.min())
    t_abs = np.unique(fl.pos_t_s[(fl.pos_t_s >= lo) & (fl.pos_t_s < t_end)])
    if t_abs.size < 2:
        raise TlogError(f"fewer than 2 samples between the time origin ({t0_boot:.3f} s, "
                        f"{source}) and the end of the flight ({t_end:.3f} s)")
    q, v = _paper_states(fl, t_abs)
    t_rel = t_abs - t0_boot
    r = np.empty_like(q)
    for k, t in enumerate(t_rel):
        r[k], _, ddr = trajectory.evaluate(t)
        r[k, 0], r[k, 1] = flat_attitude(ddr[3:], r[k, 2])
    sto = _sto(fl, t_abs)
    if sto is not None:
        r[:, :2] = sto[:, 12:14]
    q[:, 2] += 2 * math.pi * np.round((r[0, 2] - q[0, 2]) / (2 * math.pi))  # yaw branch
    err = r - q
    late = t_rel >= POSITION_RMS_FROM_S  # an empty window is n/a, never NaN
    return FlightAnalysis(
        t_rel, q, v, r, None if sto is None else sto[:, STO_VHAT], t0_boot, source,
        "controller (DEBUG_FLOAT_ARRAY sto)" if sto is not None else "flatness (from ddr)",
        trajectory.kind, tracking_metrics(t_rel, err),
        position_rms_m(t_rel, err[:, 3:], POSITION_RMS_FROM_S) if late.any() else None, fl)


_RMS_NA = (f"n/a: no sample at t >= {POSITION_RMS_FROM_S:g} s after the time origin (the "
           f"flight is shorter)")


def rms_text(rms_m: float | None, unit_m: float = 1.0, fmt: str = ".4f", unit: str = "m") -> str:
    """The position RMS for a person: the number, or "n/a" with the reason."""
    return f"{rms_m / unit_m:{fmt}} {unit}" if rms_m is not None else _RMS_NA


def write_figures(an: FlightAnalysis, out: Path, title: str) -> list[Path]:
    """tracking.png, path3d.png, errors.png and (with estimates) sto.png in the folder `out`
    (new files: quadsto_sitl.figures refuses to replace one)."""
    paths = [figures.tracking(out / "tracking.png", an.t_s, an.q, an.r, f"Tracking: {title}"),
             figures.path3d(out / "path3d.png", an.q[:, 3:], an.r[:, 3:], f"3-D path: {title}"),
             figures.errors(out / "errors.png", an.t_s, an.r - an.q, f"Tracking errors: {title}")]
    if an.vhat is not None:
        paths.append(figures.estimates(out / "sto.png", an.t_s, an.v, an.vhat,
                                       f"STO estimates vs truth: {title}"))
    return paths


def markdown(an: FlightAnalysis, source: str, figure_paths: list[Path], extra: str = "") -> str:
    """The report text (figures referenced by file name, next to report.md)."""
    d = an.document()
    lines = [f"# Flight report: {source}", "",
             f"- vehicle: system {d['sysid']}; trajectory `{d['trajectory']}`",
             f"- time origin: {d['t0_source']} at boot time {d['t0_boot_s']:.3f} s; "
             f"{d['samples']} samples over {d['duration_s']:.2f} s",
             f"- roll/pitch reference: {d['attitude_reference']}",
             f"- 3-D position RMS error after {POSITION_RMS_FROM_S:g} s: "
             f"{rms_text(d['position_rms_m'])}",
             f"- tlog: {d['tlog']['frames']} frames, {d['tlog']['unknown_frames']} of unknown "
             f"type, {d['tlog']['skipped_bytes']} bytes skipped", ""]
    if extra:
        lines += [extra, ""]
    lines += ["| state | ISE | IAE | RMS | max abs error |", "|---|---:|---:|---:|---:|"]
    for n, m in d["metrics"].items():
        lines.append(f"| {n} | {m['ise']:.6f} | {m['iae']:.6f} | {m['rms']:.6f} | "
                     f"{d['max_abs_error'][n]:.4f} |")
    events = an.flight.statustext
    if events:
        lines += ["", "## Vehicle messages (STATUSTEXT)", ""]
        lines += [f"- t = {t - an.t0_boot_s:+.3f} s: {text}" for t, _, text in events[:40]]
        if len(events) > 40:
            lines.append(f"- ... {len(events) - 40} more")
    lines += ["", "## Figures", ""]
    lines += [f"![{p.stem}]({p.name})" for p in figure_paths]
    return "\n".join(lines) + "\n"


def write_report(an: FlightAnalysis, out: str | Path, source: str, extra: str = "",
                 extra_doc: dict | None = None, *, force: bool = False,
                 inputs: tuple = ()) -> dict:
    """Write report.md, metrics.json and the figures into the folder `out`; return the JSON
    document written (strict JSON: quadsto_sitl.jsonout).

    The files are made in a temporary folder beside `out`, which becomes `out` when all are
    written (quadsto_sitl.safe_output.atomic_dir): an `out` that exists is refused unless
    `force` (then each file is replaced whole, other files left alone), one that is or holds
    one of `inputs` always (OutputError); a failure leaves `out` as it was."""
    out = Path(out)
    with atomic_dir(out, inputs=inputs, force=force) as tmp:
        made = write_figures(an, tmp, source)
        paths = [out / p.name for p in made]
        doc = an.document() | (extra_doc or {})
        doc["figures"] = [str(p) for p in paths]
        doc["report"] = str(out / "report.md")
        write_text(tmp / "report.md", markdown(an, source, paths, extra))
        write_text(tmp / "metrics.json", jsonout.dumps(doc, indent=2))
    return doc


# ---------------------------------------------------------------------------- CLI

def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("tlog", help="telemetry log (quadsto, MAVProxy or QGroundControl .tlog)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="directory for report.md, metrics.json and figures (default: RUN_report)")
    p.add_argument("--json", action="store_true", help="print the metrics document as JSON")
    p.add_argument("--force", action="store_true",
                   help="write into an existing --out (each file replaced whole)")
    p.add_argument("--trajectory", default="helix", choices=tuple(KINDS),
                   help="reference the flight is compared with, as `quadsto-sitl offboard "
                        "--trajectory` flies it (default helix)")
    p.add_argument("--t0", default="auto", metavar="auto|setpoint|arm|SECONDS",
                   help="trajectory time origin, vehicle boot time (default: first setpoint "
                        "with thrust, else arming)")
    p.add_argument("--duration-s", type=float, default=None,
                   help="analyse at most this long after the time origin")
    p.add_argument("--sysid", type=int, default=None,
                   help="vehicle system id (default: the first autopilot in the log)")


def run(args) -> int:
    if args.t0 not in ("auto", "setpoint", "arm"):
        try:
            float(args.t0)
        except ValueError:
            print(f"quadsto-gcs report: --t0 must be auto, setpoint, arm or seconds, "
                  f"got {args.t0!r}", file=sys.stderr)
            return EXIT_BAD_INPUT
    if args.duration_s is not None and not (math.isfinite(args.duration_s)
                                            and args.duration_s > 0):
        print("quadsto-gcs report: --duration-s must be > 0", file=sys.stderr)
        return EXIT_BAD_INPUT
    tlog = Path(args.tlog)
    out = Path(args.out) if args.out else tlog.with_name(tlog.stem + "_report")
    try:
        an = analyse(load_flight(tlog, args.sysid), by_name(args.trajectory), args.t0,
                     args.duration_s)
        if an.flight.first_setpoint_time_s() is None:
            print(f"quadsto-gcs report: note: {tlog} holds no controller setpoints; compared "
                  f"from {an.t0_source} as asked", file=sys.stderr)
        with sigterm_as_exit():  # a stopped report removes its temporary folder
            doc = write_report(an, out, tlog.name, extra_doc={"source": str(tlog)},
                               force=args.force, inputs=(tlog,))
    except NoSetpointsError as exc:
        print(f"quadsto-gcs report: {tlog}: {exc}", file=sys.stderr)
        return EXIT_NO_SETPOINTS
    except (TlogError, OutputError) as exc:
        print(f"quadsto-gcs report: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        print(f"quadsto-gcs report: {exc.filename or out}: {exc.strerror}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.json:
        print(jsonout.dumps(doc))
    else:
        _print_table(doc)
    return EXIT_OK


def _print_table(doc: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"{doc['trajectory']} from {doc['t0_source']}: {doc['samples']} samples, "
                    f"{doc['duration_s']:.2f} s; position RMS after "
                    f"{POSITION_RMS_FROM_S:g} s {rms_text(doc['position_rms_m'])}")
    for col in ("state", "ISE", "IAE", "RMS"):
        t.add_column(col, justify="right")
    for s, m in doc["metrics"].items():
        t.add_row(s, f"{m['ise']:.6f}", f"{m['iae']:.6f}", f"{m['rms']:.6f}")
    con = Console()
    con.print(t)
    con.print(f"report in {doc['report']}")
