"""`quadsto-gcs monitor`'s screen rendered in-process (no terminal, no sockets): the link rate
table on an 80- and a 120-column terminal with everything the vehicle streams, and cut short."""

from __future__ import annotations

import re

import pytest
from pymavlink.dialects.v20 import common as mavlink


def _blank(msgid: int, mav):
    """A message of type `msgid` with zero fields, packed and parsed (a real header)."""
    cls = mavlink.mavlink_map[msgid]
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    msg = cls(*(b"" if t == "char" else ([0] * lengths[f] if lengths[f] else 0)
                for f, t in zip(cls.fieldnames, cls.fieldtypes)))
    return mav.parse_char(msg.pack(mav))


@pytest.mark.parametrize("width", [80, 120])
def test_link_table_shows_every_streamed_type_on_a_normal_terminal(width):
    """Everything the vehicle streams to a ground station (its GCS rates), the daemon's STO
    estimates and STATUSTEXT: each message type gets its rate/count row, also the 1 Hz
    HEARTBEAT, on an 80- and a 120-column terminal, and the screen fits 60 lines."""
    from rich.console import Console

    from gcs_tools.monitor import render
    from gcs_tools.monitor_state import MonitorState
    from vehicle.params_table import DEFAULT_GCS_RATES_HZ, STREAM_PARAMS
    from vehicle.streams import HEARTBEAT, MISSION_CURRENT

    rates = {HEARTBEAT: 1.0, MISSION_CURRENT: 1.0,
             mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY: 50.0,
             mavlink.MAVLINK_MSG_ID_STATUSTEXT: 0.5}
    rates.update({STREAM_PARAMS[n]: r for n, r in DEFAULT_GCS_RATES_HZ.items()})
    mav = mavlink.MAVLink(None, 1, 1)
    st = MonitorState()
    for tick in range(500):  # 5 s at 100 Hz, each type at its rate
        for msgid, rate in rates.items():
            if tick % max(1, round(100 / rate)) == 0:
                st.feed(_blank(msgid, mav), tick / 100)
    console = Console(width=width, height=60, record=True, force_terminal=True)
    console.print(render(st, 5.0, "test", console.width))
    screen = console.export_text()
    names = [mavlink.mavlink_map[i].msgname for i in rates]
    assert len(names) >= 15  # what the PX4-parity streams send today
    for kind in names:
        assert re.search(rf"{kind}[\s│]+\d+\.\d[\s│]+\d+", screen), (kind, screen)
    assert len(screen.splitlines()) <= 60, screen


def test_link_table_cut_short_keeps_the_heartbeat_and_counts_the_rest():
    from rich.console import Console

    from gcs_tools.monitor import MAX_LINK_ROWS, _link_table

    kinds = {f"TYPE_{i:02d}": 1000 - i for i in range(40)}
    kinds["HEARTBEAT"] = 5  # the rarest: still shown
    snap = {"link": {"messages": sum(kinds.values()), "seq_lost": 0, "loss_fraction": 0.0,
                     "max_gap_s": 0.0, "silent_s": 0.0, "counts": kinds,
                     "rates_hz": {k: 1.0 for k in kinds}}}
    console = Console(width=80, record=True)
    console.print(_link_table(snap, 80))
    screen = console.export_text()
    assert re.search(r"HEARTBEAT[\s│]+1\.0[\s│]+5\b", screen), screen
    shown = [k for k in kinds if re.search(rf"\b{k}\b", screen)]
    cells = 2 * MAX_LINK_ROWS  # two groups on 80 columns
    assert len(shown) == cells - 1
    rest = [k for k in kinds if k not in shown]
    assert re.search(rf"\+{len(rest)} more types[\s│]+{sum(kinds[k] for k in rest)}\b", screen)
