"""Frame authentication: a keyed MAC over every frame, its key expression and its writer's role.

Each run has a secret key of :data:`KEY_BYTES` random bytes (made by the orchestrator, or
by ``ncs keygen`` for processes started by hand, and kept in a file only its owner can
read). Every frame a process puts travels with an *attachment* of :data:`TAG_BYTES` + 10
bytes, next to the payload, never inside it: the frame the relay emulates and the monitor
counts is the same with and without authentication. The attachment is::

    version (1) ‖ role (1) ‖ counter (8, big-endian) ‖ tag (16)

with ``tag = BLAKE2b-128(key = run key, person = "ncs-frame-v1")`` over the key expression
the frame is put on (length-prefixed), the first 10 bytes and the payload. A receiver
(:class:`Verifier`, one per key) knows who writes there (:func:`network.keys.writer_of`)
and rejects, with the cause counted:

- ``auth``: no attachment, a malformed one, or a tag that does not verify (a forgery, a
  frame of another run, a bit flipped by someone else than the relay);
- ``key``: a frame whose role is not the key's writer (e.g. a measurement moved from
  ``uplink/tx`` to ``downlink/rx``; moved with its role intact, it fails ``auth``, since
  the tag covers the key);
- ``replay``: a counter seen before on this key, older than the last :data:`WINDOW`
  counters accepted there, or not of now: the counter is the writer's clock when it signed
  (ns since the epoch, strictly increasing per publisher, so every put is unique, duplicates
  the relay makes on purpose included), and a frame signed more than :data:`FRESH_S` ago
  (or :data:`AHEAD_S` ahead: clocks of hosts differ) is refused. So a frame recorded in an
  earlier run with the same key and run id cannot be replayed into a later one once it is
  :data:`FRESH_S` old, though each receiver's window starts empty.

Keyed BLAKE2b is stdlib (:mod:`hashlib`), one C call per frame and faster than HMAC-SHA256
here; 128-bit tags are what IPsec and TLS truncate to. All processes of a run share the one
key, so authentication keeps out whoever does not hold it (another host, another run, an
outside Zenoh client), not a compromised process of the run; Zenoh's ACL
(``ncs secure-config``) limits each role's puts at the router as well.
"""

from __future__ import annotations

import bisect
import hashlib
import hmac
import os
import secrets
import stat
import threading
from collections.abc import Callable
from pathlib import Path

from ncs.core.errors import ConfigError, WireError
from ncs.network.keys import ROLES

KEY_BYTES = 32
TAG_BYTES = 16
VERSION = 1
HEADER_BYTES = 10
ATTACHMENT_BYTES = HEADER_BYTES + TAG_BYTES
#: How many of the newest counters on a key a receiver remembers (older ones are refused).
WINDOW = 64
#: A frame signed longer ago than this is refused as a replay (a run's frames arrive within ms).
FRESH_S = 30.0
#: A frame signed up to this far ahead of the receiver's clock is accepted (clocks of hosts differ).
AHEAD_S = 10.0
_PERSON = b"ncs-frame-v1"
_ROLE_CODE = {role: i for i, role in enumerate(ROLES)}


class RunSecret:
    """A run's secret key."""

    __slots__ = ("_key",)

    def __init__(self, key: bytes) -> None:
        if type(key) is not bytes or len(key) != KEY_BYTES:
            raise ConfigError(f"run key: expected {KEY_BYTES} bytes")
        self._key = key

    def __repr__(self) -> str:  # never print the key
        return "RunSecret(<hidden>)"

    @classmethod
    def generate(cls) -> RunSecret:
        return cls(secrets.token_bytes(KEY_BYTES))

    @property
    def key(self) -> bytes:
        return self._key

    def save(self, path: Path) -> None:
        """Write the key as hex to a new file readable by its owner only (0600)."""
        path = Path(path)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as handle:
            handle.write(self._key.hex() + "\n")

    @classmethod
    def load(cls, path: Path) -> RunSecret:
        """Read a key file written by :meth:`save`; refuse one that others may read or write."""
        path = Path(path)
        try:
            mode = path.stat().st_mode
            text = path.read_text(encoding="ascii", errors="replace").strip()
        except OSError as exc:
            raise ConfigError(f"--key-file: expected a readable key file, got {path} ({exc.strerror})") from None
        if mode & (stat.S_IRWXG | stat.S_IRWXO):
            raise ConfigError(f"--key-file: {path} may be read by others (mode {stat.S_IMODE(mode):o}); "
                              f"expected 600 (chmod 600 {path})")
        try:
            key = bytes.fromhex(text)
        except ValueError:
            key = b""
        if len(key) != KEY_BYTES:
            raise ConfigError(f"--key-file: expected {2 * KEY_BYTES} hex digits in {path} (ncs keygen writes one)")
        return cls(key)


def _base(secret: RunSecret, key_expr: str) -> hashlib.blake2b:
    encoded = key_expr.encode()
    base = hashlib.blake2b(key=secret.key, digest_size=TAG_BYTES, person=_PERSON)
    base.update(len(encoded).to_bytes(2, "big"))
    base.update(encoded)
    return base


class Signer:
    """Makes the attachment of every frame one publisher puts on ``key_expr`` as ``role``.

    ``clock()`` gives the time in ns since the epoch (``time.time_ns``): each frame's counter is
    the time it was signed, made strictly increasing.
    """

    def __init__(self, secret: RunSecret, key_expr: str, role: str, clock: Callable[[], int]) -> None:
        self._base = _base(secret, key_expr)
        self._prefix = bytes((VERSION, _ROLE_CODE[role]))
        self._clock = clock
        self._last = 0
        self._lock = threading.Lock()  # puts from several threads get distinct counters

    def sign(self, payload: bytes) -> bytes:
        with self._lock:
            counter = self._last = max(self._last + 1, self._clock())
        header = self._prefix + counter.to_bytes(8, "big")
        mac = self._base.copy()
        mac.update(header)
        mac.update(payload)
        return header + mac.digest()


class ReplayWindow:
    """Counters accepted once each, if newer than the oldest of the last :data:`WINDOW` accepted
    (IPsec's anti-replay window, counted in frames since the counters are clock readings)."""

    __slots__ = ("newest",)

    def __init__(self) -> None:
        self.newest: list[int] = []  # the last WINDOW counters accepted, ascending

    def accept(self, counter: int) -> bool:
        newest = self.newest
        if len(newest) == WINDOW and counter <= newest[0]:
            return False
        at = bisect.bisect_left(newest, counter)
        if at < len(newest) and newest[at] == counter:
            return False
        newest.insert(at, counter)
        if len(newest) > WINDOW:
            del newest[0]
        return True


class Verifier:
    """Checks the frames put on ``key_expr``, whose only writer is ``writer``."""

    def __init__(self, secret: RunSecret, key_expr: str, writer: str, clock: Callable[[], int]) -> None:
        self._base = _base(secret, key_expr)
        self._writer = _ROLE_CODE[writer]
        self.writer = writer
        self._clock = clock
        self._window = ReplayWindow()
        self._lock = threading.Lock()

    def check(self, payload: bytes, attachment: bytes | None) -> None:
        """Return if the frame is authentic and new here; raise WireError (auth, key, replay) if not."""
        self.accept(self.authenticate(payload, attachment))

    def authenticate(self, payload: bytes, attachment: bytes | None) -> int:
        """The frame's counter if it is authentic (its writer's, unaltered); raise WireError (auth, key) if not."""
        if attachment is None or len(attachment) != ATTACHMENT_BYTES or attachment[0] != VERSION:
            raise WireError("expected an authenticated frame, got no valid attachment", "auth")
        header, tag = attachment[:HEADER_BYTES], attachment[HEADER_BYTES:]
        if header[1] != self._writer:
            claimed = ROLES[header[1]] if header[1] < len(ROLES) else "an unknown role"
            raise WireError(f"expected a frame written by the {self.writer}, got one by {claimed}", "key")
        mac = self._base.copy()
        mac.update(header)
        mac.update(payload)
        if not hmac.compare_digest(mac.digest(), tag):
            raise WireError("expected an authenticated frame, got a tag that does not verify", "auth")
        return int.from_bytes(header[2:], "big")

    def accept(self, counter: int) -> None:
        """Return if an authentic frame's ``counter`` is new here; raise WireError (replay) if not."""
        age_s = (self._clock() - counter) / 1e9
        if not -AHEAD_S <= age_s <= FRESH_S:
            raise WireError(f"expected a frame signed within the last {FRESH_S:g} s, got one signed "
                            f"{age_s:.3g} s ago", "replay")
        with self._lock:
            if not self._window.accept(counter):
                raise WireError("expected a new frame, got a replay", "replay")
