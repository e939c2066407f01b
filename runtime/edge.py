"""A process's edge: what it admits from Zenoh, what it signs, and what it refused, by cause.

Every sample a process subscribes to passes :meth:`Edge.admit` first, on Zenoh's thread,
before any handler sees it: the size is checked before anything else reads the payload,
then (unless the run is ``--insecure``) the attachment's MAC, the writer's role and the
replay window (:mod:`network.auth`). What fails is counted in :class:`Rejections` under
its cause and dropped there, at the cost of one keyed hash. The handlers count what they
refuse afterwards (``crc``, ``decode``, ``schema``, ``range``, ``protocol``) in the same
:class:`Rejections`, which every process's final report carries as ``rejected``.
"""

from __future__ import annotations

import sys
import threading
import time
from typing import Any

from ncs.config.fleet import MAX_ROBOTS
from ncs.core.errors import WireError
from ncs.network.auth import ATTACHMENT_BYTES, RunSecret, Signer, Verifier
from ncs.network.keys import RunKeys, writer_of
from ncs.network.wire import MAX_FRAME_BYTES, MAX_SMALL_FRAME_BYTES

#: At most this many keys get a verifier of their own, each once it has carried an authentic frame:
#: room for every key the largest fleet's processes write (7 per robot) and the run's own.
MAX_VERIFIERS = 8 * MAX_ROBOTS + 64
#: At most this many keys are named in a process's rejections (the rest are counted as "other").
MAX_REPORTED_KEYS = 256
INSECURE_WARNING = ("warning: --insecure: frames are not authenticated; anyone who can reach the Zenoh network "
                    "can forge, replay or inject them")


class Rejections:
    """Frames refused, by cause and by key (the key relative to the run's root), thread-safe."""

    def __init__(self, keys: RunKeys | None = None) -> None:
        self._root = keys.root + "/" if keys is not None else ""
        self.by_cause: dict[str, int] = dict.fromkeys(WireError.CAUSES, 0)
        self.by_key: dict[str, dict[str, int]] = {}
        self._lock = threading.Lock()

    def count(self, key: str, cause: str) -> None:
        name = key[len(self._root):] if self._root and key.startswith(self._root) else key
        with self._lock:
            self.by_cause[cause] = self.by_cause.get(cause, 0) + 1
            per_key = self.by_key.get(name)
            if per_key is None:
                if len(self.by_key) >= MAX_REPORTED_KEYS:
                    name, per_key = "other", self.by_key.setdefault("other", {})
                else:
                    per_key = self.by_key[name] = {}
            per_key[cause] = per_key.get(cause, 0) + 1

    @property
    def total(self) -> int:
        return sum(self.by_cause.values())

    def report(self) -> dict[str, Any]:
        """``{"size": n, …, "total": n, "by_key": {"data/r0/uplink/rx": {"auth": n}, …}}``."""
        with self._lock:
            return {**self.by_cause, "total": sum(self.by_cause.values()),
                    "by_key": {key: dict(causes) for key, causes in sorted(self.by_key.items())}}


def frame_limit(key: str) -> int:
    """The longest payload admitted on ``key``: status reports may be long, nothing else is."""
    return MAX_FRAME_BYTES if "/ctl/status/" in key else MAX_SMALL_FRAME_BYTES


class SignedPublisher:
    """A Zenoh publisher whose every put carries the frame's MAC as its attachment."""

    def __init__(self, publisher: Any, signer: Signer | None) -> None:
        self._publisher = publisher
        self._sign = signer.sign if signer is not None else None

    def put(self, frame: bytes) -> None:
        if self._sign is None:
            self._publisher.put(frame)
        else:
            self._publisher.put(frame, attachment=self._sign(frame))

    def undeclare(self) -> None:
        self._publisher.undeclare()


class Edge:
    """Admission and signing for one process (``secret`` None: ``--insecure``, sizes checked only)."""

    def __init__(self, secret: RunSecret | None, keys: RunKeys, role: str,
                 rejections: Rejections | None = None) -> None:
        self.secret = secret
        self.keys = keys
        self.role = role
        self.rejections = rejections if rejections is not None else Rejections(keys)
        self.admitted = 0
        self._verifiers: dict[str, Verifier] = {}
        self._lock = threading.Lock()

    @property
    def secure(self) -> bool:
        return self.secret is not None

    def warn_if_insecure(self) -> None:
        if self.secret is None:
            print(INSECURE_WARNING, file=sys.stderr, flush=True)

    def signer(self, key: str) -> Signer | None:
        return Signer(self.secret, key, self.role, time.time_ns) if self.secret is not None else None

    def wrap(self, publisher: Any, key: str) -> SignedPublisher:
        return SignedPublisher(publisher, self.signer(key))

    def _verify(self, key: str, body: bytes, tag: bytes | None) -> WireError | None:
        try:
            verifier = self._verifiers.get(key)
            if verifier is not None:
                verifier.check(body, tag)
            else:
                self._first_frame(key, body, tag)
        except WireError as exc:
            # Without its traceback: the traceback's frames reach the caller's, which holds the error,
            # a cycle that would keep every refused frame (up to Zenoh's largest) alive until a gc pass.
            return exc.with_traceback(None)
        return None

    def _first_frame(self, key: str, body: bytes, tag: bytes | None) -> None:
        """A frame on a key without a verifier: the key gets one (and its replay window) only with an
        authentic frame, so frames on made-up keys, which need no secret, can never fill the table."""
        writer = writer_of(key)
        if writer is None or not key.startswith(self.keys.root + "/"):
            raise WireError(f"expected a key of run {self.keys.run_id} with a writer, got {key}", "key")
        candidate = Verifier(self.secret, key, writer, time.time_ns)
        counter = candidate.authenticate(body, tag)
        with self._lock:
            verifier = self._verifiers.get(key)
            if verifier is None:
                if len(self._verifiers) >= MAX_VERIFIERS:
                    raise WireError(f"expected at most {MAX_VERIFIERS} keys with authentic frames, got one more: "
                                    f"{key}", "key")
                verifier = self._verifiers[key] = candidate
        verifier.accept(counter)

    def check(self, key: str, size: int, payload: Any, attachment: Any) -> WireError | None:
        """Why a frame on ``key`` is refused (None: admitted). ``payload`` and ``attachment``
        may be Zenoh's ZBytes (converted only once the size is known to be fine)."""
        limit = frame_limit(key)
        if size > limit:
            return WireError(f"expected at most {limit} bytes, got {size}", "size")
        if self.secret is None:
            return None
        if attachment is not None and len(attachment) != ATTACHMENT_BYTES:  # before it is copied out of Zenoh
            return WireError(f"expected an attachment of {ATTACHMENT_BYTES} bytes, got {len(attachment)}", "auth")
        body = payload if type(payload) is bytes else payload.to_bytes()
        tag = attachment if attachment is None or type(attachment) is bytes else attachment.to_bytes()
        return self._verify(key, body, tag)

    def admit(self, key: str, size: int, payload: Any, attachment: Any) -> bool:
        """Whether the frame may go on to the process's handler; a refusal is counted."""
        error = self.check(key, size, payload, attachment)
        if error is not None:
            self.rejections.count(key, error.cause)
            return False
        self.admitted += 1
        return True

    def admit_sample(self, sample: Any) -> tuple[str, bytes] | None:
        """A Zenoh sample's (key, payload) if admitted, else None (counted)."""
        key = str(sample.key_expr)
        payload = sample.payload
        if not self.admit(key, len(payload), payload, sample.attachment):
            return None
        return key, payload.to_bytes()
