"""The MAVLink wire layer shared by the vehicle, the offboard daemon and the tools.

One copy of each piece of wire code, below the processes and above the numerics:

- `dialect`: pymavlink's MAVLink 2 `common` dialect (``mavlink``) and the message-id table;
- `signing`: the key parser, the signing epoch and the one signing setup;
- `parser`: the verifying parser (a forged signature moves no stream timestamp) and the
  per-datagram parse (a datagram holds whole frames: the parser restarts for each one);
- `fastpath`: the per-step telemetry decoder (ATTITUDE / LOCAL_POSITION_NED without pymavlink);
- `tlog`: the .tlog writer and reader (one timestamp rule);
- `statustext`: the MAVLink 2 STATUSTEXT chunk reassembler;
- `address`: HOST:PORT and udpin:/udpout: parsing.

Nothing here opens a socket or a process: callers own their I/O.
"""
