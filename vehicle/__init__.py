"""The simulated vehicle process: rigid-body physics behind a PX4-SITL-like MAVLink endpoint.

Modules: config (options), params_table (MAVLink parameters), core (sockets-free per-step
logic, the thing the offline engine mirrors), failsafe (the built-in lander), telemetry (MAVLink
messages from a step snapshot), link (one UDP MAVLink link with counters, signing, tlog),
streams (message-interval scheduling), clock (lockstep / real-time pacing), runner (the loop),
cli (``quadsto-vehicle``), launch (start the process from tests and tools).
"""
