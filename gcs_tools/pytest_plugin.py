"""pytest plugin `quadsto` (entry point pytest11): scripted SITL tests in a few lines.

Installed with the package, so any project's tests can use these fixtures (each a factory, so
one test can start several; everything started is stopped by PID at teardown):

``sitl_flight(duration_s=6.0, trajectory="helix", vehicle_args=(), daemon_args=(),
disturbance=None, on_running=None, ...) -> gcs_tools.sitl.Flight``
    A vehicle (lockstep by default) flown by the offboard daemon (STO + BSMC) until the daemon
    exits. `disturbance` is a Zenoh document accepted before the flight starts. The Flight has
    `.summary` (the daemon's metrics and counters), `.vehicle_stats`, `.tlog` (the vehicle's,
    every step), `.gcs_tlog` and `.telemetry` (what a ground station received), and
    `.analysis()` (gcs_tools.report on the tlog).

``sitl_vehicle(*vehicle_args, zenoh=False, offboard_port=None) -> gcs_tools.sitl.SitlVehicle``
    A bare vehicle process: `.gcs` records its GCS link (`wait_for`, `of`, `statustexts`,
    `send`), `.handle` is vehicle.launch's handle (`offboard_addr`, `gcs_addr`, `ready`).

``offboard_daemon(*daemon_args) -> quadsto_sitl.offboard_launch.OffboardHandle``
    A daemon on a free port (`.port`, `.wait_json`).

``zenoh_disturber(vehicle) -> gcs_tools.sitl.Disturber``
    `.send(document) -> event` (accepted / rejected with its reason), `.clear()`, `.show()`.

``paused_flight(pause_at_ms, vehicle_args=(), daemon_args=()) -> (daemon, vehicle, gate, gcs)``
    A lockstep flight through gcs_tools.lockstep_gate, held at `pause_at_ms` of simulated
    time: `gate.wait_paused(timeout_s)`, act on the standing flight (a command on `gcs`, a
    signal), wait for its effect, `gate.resume()`. A lockstep flight runs many times real time:
    an act timed by wall-clock waits in `sitl_flight`'s `on_running` lands wherever the machine's
    speed puts it, or after the flight; here it lands at the step asked.

Example::

    def test_hover_holds(sitl_flight):
        flight = sitl_flight(duration_s=4.0, trajectory="hover")
        assert flight.summary["position_rms_m"] < 0.05

Every port is loopback and free; every wait is bounded. Files go to the test's tmp_path.
"""

from __future__ import annotations

import pytest

# gcs_tools.sitl (pymavlink, Zenoh, the launchers) is imported inside the fixtures: the plugin
# itself loads in every pytest run of the environment it is installed in.


class _Reaper:
    """Stops what a test started, last started first."""

    def __init__(self) -> None:
        self._stops: list = []

    def add(self, stop) -> None:
        self._stops.append(stop)

    def close(self) -> None:
        errors = []
        for stop in reversed(self._stops):
            try:
                stop()
            except Exception as exc:  # keep stopping the rest
                errors.append(exc)
        self._stops.clear()
        if errors:
            raise errors[0]


@pytest.fixture
def _sitl_reaper():
    r = _Reaper()
    yield r
    r.close()


def pytest_configure(config) -> None:
    config.addinivalue_line("markers", "sitl: starts real vehicle/daemon processes on loopback")


@pytest.fixture
def sitl_vehicle(tmp_path, _sitl_reaper):
    """Factory: start a vehicle process (see the module docstring)."""
    from . import sitl
    count = [0]

    def start(*args: str, zenoh: bool = False, offboard_port: int | None = None,
              name: str = "quad1") -> sitl.SitlVehicle:
        count[0] += 1
        v = sitl.start_vehicle(*args, out_dir=tmp_path / f"vehicle{count[0]}",
                               offboard_port=offboard_port, zenoh=zenoh, name=name)
        _sitl_reaper.add(v.stop)
        return v

    return start


@pytest.fixture
def offboard_daemon(_sitl_reaper):
    """Factory: start `quadsto-sitl offboard ARGS` on a free loopback port."""
    from quadsto_sitl.offboard_launch import launch_offboard

    def start(*args: str):
        d = launch_offboard(*args)
        _sitl_reaper.add(lambda: d.__exit__(None, None, None))
        return d

    return start


@pytest.fixture
def zenoh_disturber(_sitl_reaper):
    """Factory: a Zenoh disturbance handle on a vehicle started with zenoh=True."""

    from . import sitl

    def open_(vehicle: sitl.SitlVehicle) -> sitl.Disturber:
        d = sitl.Disturber(vehicle)
        _sitl_reaper.add(d.close)
        return d

    return open_


@pytest.fixture
def paused_flight(_sitl_reaper):
    """Factory: a daemon flying a vehicle through a lockstep gate (see the module docstring)."""
    from contextlib import ExitStack

    from .lockstep_gate import gated_flight

    def start(pause_at_ms: int, vehicle_args=(), daemon_args=()):
        stack = ExitStack()
        _sitl_reaper.add(stack.close)
        return stack.enter_context(gated_flight(vehicle_args, daemon_args, pause_at_ms))

    return start


@pytest.fixture
def sitl_flight(tmp_path, _sitl_reaper):
    """Factory: fly a trajectory with the daemon; returns gcs_tools.sitl.Flight."""
    from . import sitl
    count = [0]

    def run(**kw) -> sitl.Flight:
        count[0] += 1
        kw.setdefault("keep_vehicle", False)
        flight = sitl.fly(tmp_path / f"flight{count[0]}", **kw)
        _sitl_reaper.add(flight.vehicle.stop)  # idempotent: stops whatever is left
        return flight

    return run
