"""One option vocabulary for quadsto-sitl, quadsto-vehicle and quadsto-gcs (no I/O here).

The same role has the same name in every command:

    --instance N          PX4 multi-instance addressing: sysid 1+N, Zenoh tcp/127.0.0.1:(7447+N),
                          vehicle name quad(1+N), offboard port 14540+N
    --connect ADDR        the MAVLink connection (udp:/udpin:/udpout: as pymavlink spells them)
    --zenoh-endpoint EP   the Zenoh endpoint (the vehicle listens there, tools connect there)
    --zenoh-config FILE   a standard Zenoh JSON5 config replacing the default session
    --vehicle-name NAME   <v> in the Zenoh keys quadsto/<v>/...
    --sysid N, --timeout-s S, --duration-s S, --json, --out PATH

Old spellings stay as hidden aliases that still work and say once, on stderr, what the new
name is. Every parser is made with allow_abbrev=False: a prefix is an error, never another
option.
"""

from __future__ import annotations

import argparse
import difflib
import re
import sys

__all__ = ["new_parser", "NoAbbrevParser", "add_alias", "did_you_mean", "zenoh_endpoint_for", "vehicle_name_for",
           "check_zenoh_endpoint", "check_instance", "check_mavlink_connect", "open_error", "ZENOH_BASE_PORT", "ZENOH_PROTOCOLS"]

ZENOH_BASE_PORT = 7447
ZENOH_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "unixpipe", "serial",
                   "vsock")
_ENDPOINT = re.compile(r"^(?P<proto>[a-z][a-z0-9-]*)/(?P<addr>[^\s#?]+)(?:[?#]\S*)?$")


class NoAbbrevParser(argparse.ArgumentParser):
    """An ArgumentParser that never expands prefixes; give it as add_subparsers(parser_class=)
    so every sub-command's parser is one too."""

    def __init__(self, *args, **kw) -> None:
        kw.setdefault("allow_abbrev", False)
        super().__init__(*args, **kw)


def new_parser(**kw) -> argparse.ArgumentParser:
    """An ArgumentParser that never expands prefixes (allow_abbrev=False)."""
    return NoAbbrevParser(**kw)


class _Deprecated(argparse.Action):
    """Stores like the canonical option and notes the rename once on stderr."""

    def __init__(self, option_strings, dest, canonical: str = "", prog: str = "", **kw):
        self.canonical, self.prog = canonical, prog
        super().__init__(option_strings, dest, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"{self.prog or parser.prog}: {option_string} is deprecated, use "
              f"{self.canonical}", file=sys.stderr)
        setattr(namespace, self.dest, values)


def add_alias(parser, old: str, canonical: str, dest: str, **kw) -> None:
    """A hidden `old` option that sets `dest` like `canonical` does (and says it is renamed)."""
    parser.add_argument(old, dest=dest, action=_Deprecated, canonical=canonical,
                        help=argparse.SUPPRESS, default=argparse.SUPPRESS, **kw)


def did_you_mean(name: str, known) -> str:
    """' (did you mean 'x'?)' when a known name is close to `name`, else ''."""
    close = difflib.get_close_matches(str(name), [str(k) for k in known], n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def check_instance(n: int) -> int:
    """PX4 SITL instances are 0..254 (sysid 1+N must fit MAVLink's 1..255)."""
    if not 0 <= int(n) <= 254:
        raise ValueError(f"--instance must be in 0..254, got {n}")
    return int(n)


def zenoh_endpoint_for(instance: int = 0) -> str:
    return f"tcp/127.0.0.1:{ZENOH_BASE_PORT + int(instance)}"


def vehicle_name_for(instance: int = 0) -> str:
    return f"quad{1 + int(instance)}"


def check_zenoh_endpoint(text: str, what: str = "--zenoh-endpoint") -> str:
    """A Zenoh locator PROTO/ADDRESS (e.g. tcp/127.0.0.1:7447), checked before any network I/O.

    Raises ValueError naming the option, the text and what is wrong.
    """
    m = _ENDPOINT.match(text or "")
    if m is None:
        hint = (" (a Zenoh endpoint is PROTO/HOST:PORT; udp:/udpin: are MAVLink's, for "
                "--connect)" if ":" in (text or "") and "/" not in (text or "") else "")
        raise ValueError(f"{what} {text!r} is not a Zenoh endpoint like tcp/127.0.0.1:7447"
                         + hint)
    proto, addr = m["proto"], m["addr"]
    if proto not in ZENOH_PROTOCOLS:
        raise ValueError(f"{what} {text!r}: unknown protocol {proto!r}"
                         f"{did_you_mean(proto, ZENOH_PROTOCOLS)}; known: "
                         f"{', '.join(ZENOH_PROTOCOLS)}")
    if proto in ("tcp", "udp", "tls", "quic", "ws"):
        host, sep, port = addr.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
            raise ValueError(f"{what} {text!r}: expected {proto}/HOST:PORT with a port in "
                             f"0..65535")
    return text


MAVLINK_SCHEMES = ("udp", "udpin", "udpout", "udpbcast", "tcp", "tcpin")


def check_mavlink_connect(text: str, what: str = "--connect") -> str:
    """A pymavlink connection string, checked before any socket is opened.

    udp:HOST:PORT and udpin:HOST:PORT listen (pymavlink's udp: is udpin:), udpout:HOST:PORT
    sends, tcp:/tcpin: likewise; a path (serial device, a .tlog to replay) passes as it is.
    """
    if "/" in text or text.endswith(".tlog"):
        return text  # a device or a file: opening it will say what is wrong
    scheme, sep, rest = text.partition(":")
    if not sep:
        raise ValueError(f"{what} {text!r}: expected SCHEME:HOST:PORT with SCHEME one of "
                         f"{', '.join(MAVLINK_SCHEMES)}")
    if scheme not in MAVLINK_SCHEMES:
        raise ValueError(f"{what} {text!r}: unknown scheme {scheme!r}"
                         f"{did_you_mean(scheme, MAVLINK_SCHEMES)}; known: "
                         f"{', '.join(MAVLINK_SCHEMES)}")
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"{what} {text!r}: expected {scheme}:HOST:PORT with a port in 0..65535")
    return text


def open_error(connect: str, exc: BaseException) -> str:
    """'cannot open ADDR: reason' for a MAVLink connection that failed, with the way out when
    another program holds the port."""
    reason = getattr(exc, "strerror", None) or str(exc)
    busy = getattr(exc, "errno", None) == 98
    return f"cannot open {connect}: {reason}" + (
        " (another ground station may hold it: give --connect udpin:0.0.0.0:PORT)" if busy else "")
