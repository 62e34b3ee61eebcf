"""Signing policy of a ground-station link: which messages must be signed, and where unsigned control is unsafe.

``SigningPolicy.refuses`` is asked for every message; ``unsigned_control_warning`` says when a
link that accepts unsigned control is reachable from beyond this host.
Details: docs/gcs.md, section "Module notes: autopilot/gcs/signing.py".
"""

from __future__ import annotations

import ipaddress

from autopilot.vehicle.state import VehicleState
from autopilot.wire.link import MAVLINK, Link

SIGNED_ONLY_IDS = frozenset({
    MAVLINK.MAVLINK_MSG_ID_PARAM_SET,
    MAVLINK.MAVLINK_MSG_ID_COMMAND_LONG,
    MAVLINK.MAVLINK_MSG_ID_COMMAND_INT,
    MAVLINK.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
    MAVLINK.MAVLINK_MSG_ID_SET_MODE,
    MAVLINK.MAVLINK_MSG_ID_MISSION_COUNT,
    MAVLINK.MAVLINK_MSG_ID_MISSION_CLEAR_ALL,
})
"""With ``require_signed``, these are acted on only when validly signed: the ids of the station's ``CONTROL_TYPES``."""

LOOPBACK_NAMES = frozenset({"localhost", "localhost.localdomain", "ip6-localhost"})
NETWORK_SCHEMES = frozenset({"udp", "udpin", "udpout", "udpbcast", "tcp", "tcpin"})


class SigningPolicy:
    """``require_signed`` for one link: the pymavlink callback, the station's own check, and the counters."""

    def __init__(self, link: Link, vehicle: VehicleState, require_signed: bool = False) -> None:
        self.link = link
        self.vehicle = vehicle
        self.require_signed = require_signed
        self._badsig_seen = 0

    def allow_unsigned(self, mav, msg_id: int) -> bool:
        """pymavlink's allow_unsigned_callback: called for unsigned, badly signed and replayed packets.

        Returning False makes pymavlink drop the packet (BAD_DATA "Invalid signature").
        """
        if not self.require_signed or msg_id not in SIGNED_ONLY_IDS:
            return True
        self.vehicle.count("unsigned_rejected")
        self.link.counters.rx_rejected += 1
        return False

    def refuses(self, msg) -> bool:
        """True (and counted) for an unsigned message of a signed-only type under ``require_signed``."""
        if self.require_signed and msg.get_msgId() in SIGNED_ONLY_IDS and not msg.get_signed():
            self.vehicle.count("unsigned_rejected")
            return True
        return False

    def sync_counters(self) -> None:
        """Count the link's new bad signatures (pymavlink's ``badsig_count``) in ``gcs_bad_signatures``."""
        bad = self.link.mav.signing.badsig_count
        if bad > self._badsig_seen:
            self.vehicle.count("gcs_bad_signatures", bad - self._badsig_seen)
        self._badsig_seen = bad


def link_host(url: str) -> str | None:
    """The host part of a network connection string (``udpin:0.0.0.0:14550`` -> ``0.0.0.0``); None for a
    serial device or a file. A bracketed IPv6 address loses its brackets."""
    scheme, sep, rest = url.partition(":")
    if not sep or scheme.lower() not in NETWORK_SCHEMES:
        return None
    host = rest.rsplit(":", 1)[0] if ":" in rest else rest
    return host.strip().strip("[]")


def is_loopback_host(host: str) -> bool:
    """127.0.0.0/8, ::1 or a loopback name; an empty host (every interface) or any other name is not."""
    if host.lower() in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def unsigned_control_warning(url: str, signed: bool) -> str | None:
    """The warning due for a ground-station link ``url``: None when signed or on loopback only.

    Unsigned control is accepted from any peer that claims an allowed system id, so it is
    safe only where no one else can send: this host. A serial device is warned about too,
    since a ground-station serial link is usually a telemetry radio.
    """
    if signed:
        return None
    host = link_host(url)
    if host is None:
        return f"unsigned control on serial link {url}: anyone on the radio can command; use --gcs-key"
    if is_loopback_host(host):
        return None
    return f"unsigned control on {url}: anyone who can reach it can command; use --gcs-key"
