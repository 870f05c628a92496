"""The daemon's telemetry fast path decodes exactly what pymavlink decodes, or declines."""

import os
import random
import struct

os.environ.setdefault("MAVLINK20", "1")
import numpy as np  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from quadsto_sitl.mavwire.fastpath import decode_telemetry  # noqa: E402


def _pair(mav, ms, att, lpos):
    a = mavlink.MAVLink_attitude_message(ms, *att).pack(mav)
    b = mavlink.MAVLink_local_position_ned_message(ms, *lpos).pack(mav)
    return a, b


def test_same_values_as_pymavlink_including_truncated_payloads_and_nan():
    tx = mavlink.MAVLink(None, 1, 1)
    rx = mavlink.MAVLink(None, 245, 191)
    rng = random.Random(3)
    cases = [((0.0,) * 6, (0.0,) * 6),                              # payload trimmed to 4 bytes
             ((0.1, -0.2, 3.0, 0.0, 0.0, 0.0), (1.0, 2.0, 0.0, 0.0, 0.0, 0.0)),  # trailing zeros
             ((0.1, 0.2, 0.3, float("nan"), float("nan"), float("nan")),
              (1.0, 2.0, -3.0, float("nan"), float("nan"), float("nan")))]
    cases += [(tuple(rng.uniform(-4, 4) for _ in range(6)), tuple(rng.uniform(-99, 99) for _ in range(6)))
              for _ in range(50)]
    for k, (att, lpos) in enumerate(cases):
        ms = rng.randrange(0, 2**32)
        a, b = _pair(tx, ms, att, lpos)
        for data in (a, b, a + b, b + a):
            fast = decode_telemetry(data)
            ref = rx.parse_buffer(data)
            assert fast is not None and len(fast) == len(ref)
            for (mid, sysid, compid, t, v), m in zip(fast, ref):
                assert (mid, sysid, compid, t) == (m.get_msgId(), 1, 1, m.time_boot_ms)
                names = m.fieldnames[1:]
                np.testing.assert_array_equal(np.array(v), np.array([getattr(m, n) for n in names]))


def test_declines_everything_else():
    tx = mavlink.MAVLink(None, 1, 1)
    a, b = _pair(tx, 5, (0.1,) * 6, (0.2,) * 6)
    hb = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(tx)
    bad_crc = bytearray(a)
    bad_crc[-1] ^= 0xFF
    flipped = bytearray(a)
    flipped[12] ^= 0x01
    signer = mavlink.MAVLink(None, 1, 1)
    signer.signing.secret_key = b"k" * 32
    signer.signing.sign_outgoing = True
    signed = mavlink.MAVLink_attitude_message(5, *(0.1,) * 6).pack(signer)
    v1 = mavlink.MAVLink(None, 1, 1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    # two whole frames (the 80-byte step datagram's own path): one bad CRC, a flag, another id
    fa, fb = _pair(tx, 7, (0.1,) * 3 + (float("nan"),) * 3, (0.2,) * 3 + (float("nan"),) * 3)
    assert len(fa + fb) == 80 and decode_telemetry(fa + fb) is not None
    crc2, flag2, id2 = bytearray(fa + fb), bytearray(fa + fb), bytearray(fa + fb)
    crc2[-2] ^= 0x10
    flag2[42] = 0x01
    id2[47] = 31
    for data in (hb, a + hb, bytes(bad_crc), bytes(flipped), signed, a[:-1], a + b[:5], b"",
                 os.urandom(40), struct.pack("<B", 0xFD) * 30, bytes(crc2), bytes(flag2),
                 bytes(id2), os.urandom(80)):
        assert decode_telemetry(data) is None
