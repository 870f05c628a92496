"""Every frame a link sends has the next MAVLink sequence number (as pymavlink's send() and
PX4 do), so a ground station's loss count means something."""

from __future__ import annotations

import pytest

from vehicle.launch import Peer, launch_vehicle


def _steps(msgs) -> list[int]:
    seqs = [m.get_seq() for m in msgs]
    return [(b - a) % 256 for a, b in zip(seqs, seqs[1:])]


@pytest.mark.sitl
def test_vehicle_links_count_their_frames():
    with Peer() as gcs, Peer() as ctl:
        with launch_vehicle("--clock", "lockstep", gcs_target=gcs.port,
                            offboard_target=ctl.port) as v:
            g = gcs.collect(1.5)
            o = ctl.collect(1.5)
            v.stop()
    assert len(g) > 100 and len(o) > 5
    # loopback loses nothing: each link's frames are numbered 1 apart, wrapping at 256
    assert set(_steps(g)) == {1} and set(_steps(o)) == {1}
    assert len({m.get_seq() for m in g}) > 50
