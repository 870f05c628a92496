"""The offboard daemon (`quadsto-sitl offboard`): the STO + BSMC cascade flying a vehicle over
MAVLink, PX4 offboard style.

- `config`: the command line, parsed and checked once into a frozen `DaemonConfig`;
- the per-sample logic (telemetry in, group-0 controls out) is quadsto_sitl.offboard_core, one
  layer down: the offline mirror and the vehicle's onboard autopilot drive it too;
- `events`: what goes into the supervisor and the actions that come out;
- `supervisor`: `OffboardSupervisor`, every decision (phases, restart/disarm/gap detection,
  the end of the flight), without sockets; `record`: its counters, segments and summary;
- `runlog`: the --log CSV; `shell`: the process (socket, encoding, signals, output).
"""
