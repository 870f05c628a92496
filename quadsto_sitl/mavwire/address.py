"""Network addresses on command lines: HOST:PORT and pymavlink-style udpin:/udpout: endpoints."""

from __future__ import annotations

from ..errors import ConfigError

__all__ = ["AddressError", "parse_address", "parse_endpoint", "ENDPOINT_MODES"]

ENDPOINT_MODES = ("udpin", "udpout")


class AddressError(ConfigError):
    """An address that cannot be used (a configuration error); the message says why."""


def _port(text: str, what: str) -> int:
    try:
        p = int(text)
    except ValueError:
        raise AddressError(f"{what}: port must be a number, got {text!r}") from None
    if not 0 <= p <= 65535:
        raise AddressError(f"{what}: port {p} out of range")
    return p


def parse_address(text: str, default_host: str = "127.0.0.1", what: str | None = None
                  ) -> tuple[str, int]:
    """'host:port', ':port' or 'port' -> (host, port); an empty host is `default_host`."""
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = default_host, text
    return (host or default_host, _port(port, what or f"address {text!r}"))


def parse_endpoint(text: str, what: str = "--connect") -> tuple[str, str, int]:
    """'udpin:HOST:PORT' / 'udp:HOST:PORT' (pymavlink's spelling of udpin) /
    'udpout:HOST:PORT' -> (mode, host, port), mode udpin or udpout."""
    parts = text.split(":")
    if len(parts) != 3 or parts[0] not in ENDPOINT_MODES + ("udp",):
        raise AddressError(f"{what} must be udpin:HOST:PORT (or udp:, as pymavlink spells it) "
                           f"or udpout:HOST:PORT, got {text!r}")
    return "udpin" if parts[0] == "udp" else parts[0], parts[1], _port(parts[2], what)
