"""A process's edge (runtime/edge.py), written for mutants that survived the mutation run of the two security
modules and for the parts no unit test reached (signing publishers, Zenoh samples). Zenoh's objects are
stood in for by tiny fakes (a publisher that records its puts, ZBytes with ``len`` and ``to_bytes``), and
the edge's clock (``time.time_ns``) by a fixed reading. Expectations come from the docstrings and
docs/security.md: keys reported relative to the run's root, the causes counted, the attachment's length.
"""

from __future__ import annotations

import types

import pytest

import ncs.runtime.edge as edge_module
from ncs.core.errors import WireError
from ncs.network.auth import RunSecret, Signer, Verifier
from ncs.network.keys import ROLES, RunKeys
from ncs.runtime.edge import INSECURE_WARNING, Edge, Rejections, SignedPublisher

SECRET = RunSecret(bytes(range(32)))
KEYS = RunKeys("m1")
ROBOT = KEYS.robot(0)
NOW = 1_700_000_000_000_000_000


@pytest.fixture
def clock(monkeypatch) -> types.SimpleNamespace:
    """The edge's ``time.time_ns``, fixed at NOW (tests may move it)."""
    reading = types.SimpleNamespace(now=NOW)
    monkeypatch.setattr(edge_module, "time", types.SimpleNamespace(time_ns=lambda: reading.now))
    return reading


class FakeBytes:
    """Zenoh's ZBytes as the edge uses it: a length and a copy out (no indexing, no buffer protocol)."""

    def __init__(self, data: bytes) -> None:
        self._data = data

    def __len__(self) -> int:
        return len(self._data)

    def to_bytes(self) -> bytes:
        return self._data


class FakePublisher:
    def __init__(self) -> None:
        self.puts: list[tuple[bytes, bytes | None]] = []

    def put(self, payload, attachment=None) -> None:
        self.puts.append((payload, attachment))


def _sample(key: str, payload: bytes, attachment: bytes | None):
    return types.SimpleNamespace(key_expr=_KeyExpr(key),
                                 payload=FakeBytes(payload),
                                 attachment=None if attachment is None else FakeBytes(attachment))


class _KeyExpr:
    """Zenoh's KeyExpr: its str is the key."""

    def __init__(self, key: str) -> None:
        self._key = key

    def __str__(self) -> str:
        return self._key


def _signed(key: str, payload: bytes, role: str, counter: int = NOW) -> bytes:
    return Signer(SECRET, key, role, lambda: counter).sign(payload)


def _counter(attachment: bytes) -> int:
    return int.from_bytes(attachment[2:10], "big")


# -- Rejections: by cause, by key relative to the run's root, at most MAX_REPORTED_KEYS keys -------------
def test_without_run_keys_every_key_is_reported_whole() -> None:
    rejections = Rejections()
    for key in ("ncs/m1/data/r0/uplink/rx", "XXXX/data/r0/uplink/rx", "elsewhere"):
        rejections.count(key, "auth")
    assert rejections.report()["by_key"] == {"XXXX/data/r0/uplink/rx": {"auth": 1}, "elsewhere": {"auth": 1},
                                             "ncs/m1/data/r0/uplink/rx": {"auth": 1}}


def test_a_key_of_the_run_is_reported_relative_to_its_root_and_a_key_of_another_run_whole() -> None:
    rejections = Rejections(KEYS)
    rejections.count(ROBOT.uplink_rx, "auth")                  # ncs/m1/data/r0/uplink/rx
    rejections.count("ncs/m2/data/r0/uplink/rx", "key")        # another run's: not below ncs/m1/
    rejections.count("ncs/m1x/data/r0/uplink/rx", "key")       # ncs/m1 is a prefix of it, ncs/m1/ is not
    assert rejections.report()["by_key"] == {"data/r0/uplink/rx": {"auth": 1},
                                             "ncs/m1x/data/r0/uplink/rx": {"key": 1},
                                             "ncs/m2/data/r0/uplink/rx": {"key": 1}}


def test_a_cause_outside_the_known_ones_is_counted_from_zero() -> None:
    rejections = Rejections(KEYS)
    rejections.count(ROBOT.ack, "novel")
    rejections.count(ROBOT.ack, "novel")
    report = rejections.report()
    assert report["novel"] == 2 and report["total"] == 2
    assert report["by_key"] == {"ctl/r0/ack": {"novel": 2}}


def test_keys_beyond_the_reported_bound_are_counted_as_other() -> None:
    rejections = Rejections(KEYS)
    for i in range(edge_module.MAX_REPORTED_KEYS + 2):
        rejections.count(f"{KEYS.root}/k{i}", "key")
    rejections.count(f"{KEYS.root}/k0", "auth")                 # a key already named keeps its own entry
    by_key = rejections.report()["by_key"]
    assert len(by_key) == edge_module.MAX_REPORTED_KEYS + 1
    assert by_key["other"] == {"key": 2} and by_key["k0"] == {"key": 1, "auth": 1}


# -- Edge: warnings, signing, wrapping ----------------------------------------------------------------------
class _Stream:
    def __init__(self) -> None:
        self.text, self.flushes = "", 0

    def write(self, text: str) -> int:
        self.text += text
        return len(text)

    def flush(self) -> None:
        self.flushes += 1


def test_an_insecure_edge_warns_on_stderr_at_once_and_a_secure_one_says_nothing(monkeypatch) -> None:
    err, out = _Stream(), _Stream()
    monkeypatch.setattr(edge_module.sys, "stderr", err)
    monkeypatch.setattr(edge_module.sys, "stdout", out)
    Edge(SECRET, KEYS, "plant").warn_if_insecure()
    assert (err.text, out.text) == ("", "")
    Edge(None, KEYS, "plant").warn_if_insecure()
    assert err.text == INSECURE_WARNING + "\n" and out.text == ""
    assert err.flushes >= 1                                     # flushed, not left in a buffer


def test_a_secure_edge_signs_as_its_role_on_the_key_with_its_clock(clock) -> None:
    signer = Edge(SECRET, KEYS, "controller").signer(ROBOT.downlink_tx)
    attachment = signer.sign(b"command")
    verifier = Verifier(SECRET, ROBOT.downlink_tx, "controller", lambda: NOW)
    assert verifier.authenticate(b"command", attachment) == NOW
    assert attachment[1] == ROLES.index("controller")


def test_an_insecure_edge_has_no_signer_and_its_publishers_put_bare_frames() -> None:
    edge = Edge(None, KEYS, "controller")
    assert edge.signer(ROBOT.downlink_tx) is None
    publisher = FakePublisher()
    edge.wrap(publisher, ROBOT.downlink_tx).put(b"command")
    assert publisher.puts == [(b"command", None)]


def test_a_wrapped_publisher_puts_the_frame_with_its_attachment_for_that_key(clock) -> None:
    publisher = FakePublisher()
    Edge(SECRET, KEYS, "controller").wrap(publisher, ROBOT.downlink_tx).put(b"command")
    [(frame, attachment)] = publisher.puts
    assert frame == b"command" and len(attachment) == 26
    assert Verifier(SECRET, ROBOT.downlink_tx, "controller", lambda: NOW).authenticate(b"command", attachment) == NOW


# -- SignedPublisher -------------------------------------------------------------------------------------------
def test_a_signed_publisher_puts_each_frame_with_the_signers_attachment() -> None:
    publisher = FakePublisher()
    signed = SignedPublisher(publisher, Signer(SECRET, ROBOT.uplink_tx, "plant", lambda: NOW))
    signed.put(b"m0")
    signed.put(b"m1")
    verifier = Verifier(SECRET, ROBOT.uplink_tx, "plant", lambda: NOW)
    assert [frame for frame, _ in publisher.puts] == [b"m0", b"m1"]
    assert [verifier.authenticate(frame, attachment) for frame, attachment in publisher.puts] == [NOW, NOW + 1]


def test_a_publisher_without_a_signer_puts_bare_frames() -> None:
    publisher = FakePublisher()
    SignedPublisher(publisher, None).put(b"m0")
    assert publisher.puts == [(b"m0", None)]


# -- Edge.check and admit ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("key", [
    "ncs/m2/data/r0/uplink/tx",         # a key with a writer, of another run
    "ncs/m1/data/r0/sideways/tx",       # a key of this run without a writer
    "ncs/m1/ctl/r0/unknown",
])
def test_a_first_frame_on_a_key_of_another_run_or_without_a_writer_is_refused_by_key(clock, key: str) -> None:
    edge = Edge(SECRET, KEYS, "controller")
    error = edge.check(key, 2, b"m0", _signed(key, b"m0", "plant"))
    assert isinstance(error, WireError)
    assert str(error) == f"expected a key of run m1 with a writer, got {key}"
    assert error.cause == "key"


def test_two_first_frames_on_a_key_share_one_replay_window(clock) -> None:
    # Two threads may both find no verifier for a key and go to _first_frame: the second must use the
    # verifier the first installed, so the same frame twice is a replay, not two fresh windows.
    edge = Edge(SECRET, KEYS, "controller")
    attachment = _signed(ROBOT.uplink_rx, b"m0", "relay")
    edge._first_frame(ROBOT.uplink_rx, b"m0", attachment)
    with pytest.raises(WireError, match=r"^expected a new frame, got a replay$") as caught:
        edge._first_frame(ROBOT.uplink_rx, b"m0", attachment)
    assert caught.value.cause == "replay"


def test_zenoh_bytes_are_copied_out_before_they_are_verified(clock) -> None:
    edge = Edge(SECRET, KEYS, "controller")
    attachment = _signed(ROBOT.uplink_rx, b"m0", "relay")
    assert edge.check(ROBOT.uplink_rx, 2, FakeBytes(b"m0"), FakeBytes(attachment)) is None
    error = edge.check(ROBOT.uplink_rx, 2, FakeBytes(b"m0"), FakeBytes(attachment))
    assert str(error) == "expected a new frame, got a replay" and error.cause == "replay"


def test_an_edge_counts_its_refusals_under_keys_relative_to_the_run_root(clock) -> None:
    edge = Edge(SECRET, KEYS, "controller")
    assert not edge.admit(ROBOT.uplink_rx, 2, b"m0", None)
    assert edge.rejections.report()["by_key"] == {"data/r0/uplink/rx": {"auth": 1}}


# -- Edge.admit_sample -----------------------------------------------------------------------------------------
def test_an_authentic_sample_is_admitted_as_its_key_and_payload(clock) -> None:
    edge = Edge(SECRET, KEYS, "controller")
    sample = _sample(ROBOT.uplink_rx, b"m0", _signed(ROBOT.uplink_rx, b"m0", "relay"))
    assert edge.admit_sample(sample) == (ROBOT.uplink_rx, b"m0")
    assert edge.admitted == 1 and edge.rejections.total == 0


@pytest.mark.parametrize(("key", "payload", "attachment", "cause"), [
    (ROBOT.uplink_rx, b"m0", None, "auth"),                                          # no attachment
    (ROBOT.uplink_rx, b"m0", _signed(ROBOT.uplink_rx, b"m1", "relay"), "auth"),       # another frame's tag
    (ROBOT.uplink_rx, b"m0", _signed(ROBOT.uplink_rx, b"m0", "plant"), "key"),        # not the key's writer
    (ROBOT.uplink_rx, bytes(513), _signed(ROBOT.uplink_rx, bytes(513), "relay"), "size"),  # > 512 B
])
def test_a_sample_refused_gives_none_and_is_counted_under_its_key_and_cause(clock, key, payload, attachment,
                                                                            cause) -> None:
    edge = Edge(SECRET, KEYS, "controller")
    assert edge.admit_sample(_sample(key, payload, attachment)) is None
    assert edge.admitted == 0
    assert edge.rejections.report()["by_key"] == {"data/r0/uplink/rx": {cause: 1}}


def test_an_insecure_edge_admits_a_sample_of_any_writer_if_its_size_is_fine() -> None:
    edge = Edge(None, KEYS, "controller")
    assert edge.admit_sample(_sample(ROBOT.uplink_rx, b"m0", None)) == (ROBOT.uplink_rx, b"m0")
    assert edge.admit_sample(_sample(ROBOT.uplink_rx, bytes(513), None)) is None
    assert edge.rejections.report()["by_key"] == {"data/r0/uplink/rx": {"size": 1}}
