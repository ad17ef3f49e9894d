"""Where a link goes and how it signs: connection strings in pymavlink's ``mavutil``
style (:func:`parse_url`), one sentence for an error opening one
(:func:`describe_link_error`), and the MAVLink 2 signing key file (:func:`load_key`).

``udpin:HOST:PORT`` (listen; replies go to the last sender), ``udpout:HOST:PORT`` (send
to a peer), ``tcp:HOST:PORT`` (client), ``tcpin:HOST:PORT`` (server, one peer at a time),
and serial as ``DEVICE[,BAUD]``.
"""

from __future__ import annotations

import errno
import hashlib
import os
from dataclasses import dataclass

from aligner.errors import ConfigError


@dataclass(frozen=True)
class Endpoint:
    kind: str  # udpin | udpout | tcp | tcpin | serial | loopback (drivers/loopback.py, no URL)
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 115200

    def __str__(self) -> str:
        return f"{self.device},{self.baud}" if self.kind == "serial" else f"{self.kind}:{self.host}:{self.port}"


def parse_url(url: str) -> Endpoint:
    """Parse a connection string; a malformed one is a :class:`ConfigError` naming it."""
    if not isinstance(url, str) or not url.strip():
        raise ConfigError("connection string is empty (e.g. udpin:0.0.0.0:14550, tcp:127.0.0.1:5760, /dev/ttyACM0,115200)")
    u = url.strip()
    for kind in ("udpin", "udpout", "tcpin", "tcp", "udp"):
        if u.startswith(kind + ":"):
            rest = u[len(kind) + 1:]
            host, _, port = rest.rpartition(":")
            if not host or not port.isdigit() or not 0 < int(port) < 65536:
                raise ConfigError(f"connection string {url!r}: expected {kind}:HOST:PORT with a port in 1-65535")
            return Endpoint("udpin" if kind == "udp" else kind, host, int(port))
    dev, _, baud = u.partition(",")
    if dev.startswith("/") or dev.upper().startswith("COM"):
        if baud and (not baud.isdigit() or int(baud) <= 0):
            raise ConfigError(f"connection string {url!r}: the baud rate must be a positive integer")
        return Endpoint("serial", device=dev, baud=int(baud) if baud else 115200)
    raise ConfigError(f"connection string {url!r} not understood: use udpin:, udpout:, tcp:, tcpin: or DEVICE[,BAUD]")


def describe_link_error(endpoint: Endpoint, exc: OSError) -> str:
    """One sentence for an error opening a link: what it is and what to do."""
    code = getattr(exc, "errno", None)
    if endpoint.kind == "serial":
        dev = endpoint.device
        if code == errno.ENOENT:
            return f"no such device {dev}: check the cable and the name (ls /dev/ttyACM* /dev/ttyUSB* /dev/serial/by-id)"
        if code in (errno.EACCES, errno.EPERM):
            try:
                import grp

                group = grp.getgrgid(os.stat(dev).st_gid).gr_name
            except (OSError, KeyError, ImportError):
                group = "dialout"
            return (f"permission denied on {dev}: join its group {group} (sudo usermod -aG {group} $USER, "
                    "then log in again)")
        if code == errno.EBUSY:
            return f"{dev} is busy: another program (a ground station, ModemManager) has it open"
    if code == errno.ECONNREFUSED:
        return (f"connection refused by {endpoint.host}:{endpoint.port}: nothing listens there (is the autopilot or "
                "SITL running, on that port?)")
    what = exc.strerror or str(exc) or type(exc).__name__
    return f"cannot open {endpoint}: {what}"


def load_key(path) -> bytes:
    """The MAVLink 2 signing secret from a file, as MAVProxy's ``signing setup`` makes it
    (docs/live-io.md, the signing paragraph): a file of exactly 32 bytes that are not all printable
    text is the raw key; ``hex:`` and 64 hex digits is the key in hex; any other text is a
    passphrase (whitespace at its ends dropped), whose SHA-256 is the key. The file must
    not be readable by other users."""
    try:
        st = os.stat(path)
        data = open(path, "rb").read()
    except OSError as exc:
        raise ConfigError(f"signing key {path}: {exc.strerror}") from None
    if st.st_mode & 0o077:
        raise ConfigError(f"signing key {path} is readable by other users: run chmod 600 {path}")
    if len(data) == 32 and not all(0x20 <= b < 0x7F for b in data):
        return data  # a raw key, used as it is (its bytes may be whitespace too)
    try:
        text = data.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise ConfigError(f"signing key {path} is neither a 32-byte raw key nor text (a passphrase or hex:...): "
                          f"it has {len(data)} bytes") from None
    if not text:
        raise ConfigError(f"signing key {path} is empty")
    if text.lower().startswith("hex:"):
        try:
            key = bytes.fromhex(text[4:].strip())
        except ValueError:
            key = b""
        if len(key) != 32:
            raise ConfigError(f"signing key {path}: 'hex:' must be followed by 64 hex digits (32 bytes)")
        return key
    return hashlib.sha256(text.encode("utf-8")).digest()
