"""Nothing but WireError ever leaves decode, and the frames authentication refuses."""

from __future__ import annotations

import math
import os
import stat
import time
from pathlib import Path

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ncs.core.errors import ConfigError, WireError
from ncs.network.auth import ATTACHMENT_BYTES, WINDOW, ReplayWindow, RunSecret, Signer, Verifier
from ncs.network.keys import RunKeys, writer_of
from ncs.network.wire import (
    MAX_FRAME_BYTES,
    MAX_SMALL_FRAME_BYTES,
    Command,
    Measurement,
    Status,
    decode,
    encode,
)
from tests.fuzz_frames import packed, with_crc

MEASUREMENT = Measurement(0, 7, 12, 0.12, 0.135, 1_797_000_000_000_000_000, (0.1, -0.2, 0.3), (0.0, 0.5, -0.5),
                          True, 0.4, 0.1, -0.01, (0.3, -0.2))
KINDS = (None, Measurement, Command, Status, (Measurement, Command))

json_like = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8)
                         | st.binary(max_size=8),
                         lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=4), inner,
                                                                                   max_size=4), max_leaves=30)


def decode_raises_only_wire_errors(frame: bytes) -> None:
    for kind in KINDS:
        try:
            decode(frame, kind)
        except WireError as exc:
            assert exc.cause in WireError.CAUSES


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=400))
def test_nothing_but_wire_error_leaves_decode_whatever_the_bytes(frame: bytes) -> None:
    decode_raises_only_wire_errors(frame)
    decode_raises_only_wire_errors(with_crc(frame))  # past the CRC, into the parser


@settings(max_examples=200, deadline=None)
@given(st.lists(json_like, max_size=16))
@pytest.mark.slow
def test_nothing_but_wire_error_leaves_decode_whatever_the_structure(items: list) -> None:
    try:
        frame = packed(items)
    except (ValueError, OverflowError, TypeError):
        return
    decode_raises_only_wire_errors(frame)
    decode_raises_only_wire_errors(packed([1, 1, *items]))
    decode_raises_only_wire_errors(packed([1, 20, "relay", "done", 1, "", {"x": items}]))


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 200), st.integers(0, 7))
def test_a_flipped_bit_with_a_recomputed_crc_gives_a_message_or_a_wire_error(position: int, bit: int) -> None:
    body = bytearray(encode(MEASUREMENT)[:-4])
    body[position % len(body)] ^= 1 << bit
    decode_raises_only_wire_errors(with_crc(bytes(body)))


@pytest.mark.parametrize("depth", [100, 1000, 100_000])
def test_deep_nesting_is_a_wire_error_not_a_recursion_error(depth: int) -> None:
    frame = with_crc(b"\x92" + b"\x91" * depth + b"\x01" + b"\x01")
    for kind in (None, Status):
        with pytest.raises(WireError):
            decode(frame, kind)
    nested: list = [1]
    for _ in range(20):
        nested = [nested]
    deep_report = packed([1, 20, "relay", "done", 1, "", {"a": nested}])
    with pytest.raises(WireError, match="JSON-like"):
        decode(deep_report, Status)


@pytest.mark.parametrize("version", [1.0, True, "1", [1], None])
def test_only_the_int_1_is_schema_version_1(version) -> None:
    items = msgpack.unpackb(encode(MEASUREMENT)[:-4])
    with pytest.raises(WireError, match="schema version") as caught:
        decode(packed([version, *items[1:]]))
    assert caught.value.cause == "schema"


def test_the_size_is_checked_before_parsing() -> None:
    huge = packed([1, 1, *([0] * 10_000)])
    with pytest.raises(WireError) as caught:
        decode(huge, Measurement)
    assert caught.value.cause == "size" and len(huge) > MAX_SMALL_FRAME_BYTES
    with pytest.raises(WireError) as caught:
        decode(b"\x00" * (MAX_FRAME_BYTES + 1))
    assert caught.value.cause == "size"


@pytest.mark.parametrize(("field", "value"), [("t_sim", math.nan), ("t_sim", math.inf), ("e", [1e300, math.inf, 0.0])])
def test_non_finite_numbers_are_range_errors(field: str, value) -> None:
    items = msgpack.unpackb(encode(MEASUREMENT)[:-4])
    index = 2 + list(vars(MEASUREMENT)).index(field)
    items[index] = value
    with pytest.raises(WireError) as caught:
        decode(packed(items), Measurement)
    assert caught.value.cause == "range"


# -- authentication -------------------------------------------------------------------------
#: The clock of these tests' signers and verifiers: a fixed instant, 2027-01-15 (counters still increase).
NOW_NS = 1_800_000_000_000_000_000


def CLOCK() -> int:  # noqa: N802 - passed where time.time_ns would be
    return NOW_NS


KEYS = RunKeys("auth")
ROBOT = KEYS.robot(0)


def test_every_key_has_one_writer() -> None:
    assert writer_of(ROBOT.uplink_tx) == "plant" and writer_of(ROBOT.downlink_rx) == "relay"
    assert writer_of(ROBOT.ack) == "controller" and writer_of(ROBOT.grant) == "relay"
    assert writer_of(KEYS.command) == "orchestrator" and writer_of(KEYS.status("monitor")) == "monitor"
    for key in ("ncs/auth/ctl/status/mallory", "ncs/auth/data/r0/sideways/tx", "other/auth/ctl/command",
                "ncs/a b/ctl/command", "ncs/auth/ctl/x/advance"):
        assert writer_of(key) is None


def test_a_signed_frame_verifies_once_and_only_where_it_was_put() -> None:
    secret = RunSecret.generate()
    frame = encode(MEASUREMENT)
    attachment = Signer(secret, ROBOT.uplink_tx, "plant", CLOCK).sign(frame)
    assert len(attachment) == ATTACHMENT_BYTES
    Verifier(secret, ROBOT.uplink_tx, "plant", CLOCK).check(frame, attachment)
    causes = {}
    for name, (verifier, payload, tag) in {
        "tampered": (Verifier(secret, ROBOT.uplink_tx, "plant", CLOCK), frame[:-1] + b"\x00", attachment),
        "moved": (Verifier(secret, ROBOT.uplink_rx, "relay", CLOCK), frame, attachment),
        "moved as relay": (Verifier(secret, ROBOT.uplink_rx, "relay", CLOCK), frame,
                           attachment[:1] + bytes([2]) + attachment[2:]),
        "other run's key": (Verifier(RunSecret.generate(), ROBOT.uplink_tx, "plant", CLOCK), frame, attachment),
        "none": (Verifier(secret, ROBOT.uplink_tx, "plant", CLOCK), frame, None),
        "short": (Verifier(secret, ROBOT.uplink_tx, "plant", CLOCK), frame, attachment[:-1]),
    }.items():
        with pytest.raises(WireError) as caught:
            verifier.check(payload, tag)
        causes[name] = caught.value.cause
    assert causes == {"tampered": "auth", "moved": "key", "moved as relay": "auth", "other run's key": "auth",
                      "none": "auth", "short": "auth"}


def test_a_replay_is_refused_but_reordering_within_the_window_is_not() -> None:
    secret = RunSecret.generate()
    signer = Signer(secret, ROBOT.downlink_rx, "relay", CLOCK)
    verifier = Verifier(secret, ROBOT.downlink_rx, "relay", CLOCK)
    frames = [(f"{i}".encode(), signer.sign(f"{i}".encode())) for i in range(WINDOW + 5)]
    verifier.check(*frames[1])
    verifier.check(*frames[0])  # overtaken, still new
    with pytest.raises(WireError, match="replay"):
        verifier.check(*frames[1])
    for frame in frames[2:]:
        verifier.check(*frame)
    with pytest.raises(WireError, match="replay"):
        verifier.check(*frames[2])  # fell out of the window


def test_the_window_remembers_the_newest_counters_however_far_apart() -> None:
    window = ReplayWindow()
    assert window.accept(10**12) and window.accept(1)  # counters are clock readings: gaps say nothing
    assert not window.accept(1) and not window.accept(10**12)
    for counter in range(2 * 10**12, 2 * 10**12 + WINDOW - 1):
        assert window.accept(counter)
    assert not window.accept(1)  # the oldest of the 64 + 1 accepted has left the window
    assert window.accept(10**12 + 5)  # newer than the oldest one remembered (10**12), and new
    assert not window.accept(10**12 + 2)  # that pushed 10**12 out: now older than every one remembered


@pytest.mark.parametrize(("signed_ago_s", "admitted"), [
    (0.0, True), (29.9, True), (30.1, False), (3600.0, False), (-9.9, True), (-10.1, False)])
def test_a_frame_is_refused_unless_signed_within_the_last_30_s(signed_ago_s: float, admitted: bool) -> None:
    """What keeps a frame recorded in an earlier run (same key, same run id) out of a later one."""
    secret = RunSecret.generate()
    signed_at = NOW_NS - round(signed_ago_s * 1e9)
    frame = encode(MEASUREMENT)
    attachment = Signer(secret, ROBOT.uplink_tx, "plant", lambda: signed_at).sign(frame)
    verifier = Verifier(secret, ROBOT.uplink_tx, "plant", CLOCK)
    if admitted:
        verifier.check(frame, attachment)
    else:
        with pytest.raises(WireError, match=r"expected a frame signed within the last 30 s, got one signed "
                                             r"-?[0-9.e+]+ s ago") as caught:
            verifier.check(frame, attachment)
        assert caught.value.cause == "replay"


def test_counters_increase_even_when_the_clock_stands_still_or_steps_back() -> None:
    readings = iter([100, 100, 90, 200])
    signer = Signer(RunSecret.generate(), ROBOT.uplink_tx, "plant", lambda: next(readings))
    counters = [int.from_bytes(signer.sign(b"x")[2:10], "big") for _ in range(4)]
    assert counters == [100, 101, 102, 200]


def test_the_key_file_is_its_owners_only(tmp_path: Path) -> None:
    path = tmp_path / "run.key"
    secret = RunSecret.generate()
    secret.save(path)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert RunSecret.load(path).key == secret.key
    assert "hidden" in repr(secret)
    with pytest.raises(FileExistsError):
        secret.save(path)
    os.chmod(path, 0o644)
    with pytest.raises(ConfigError, match="may be read by others"):
        RunSecret.load(path)
    bad = tmp_path / "bad.key"
    bad.write_text("abc\n")
    os.chmod(bad, 0o600)
    with pytest.raises(ConfigError, match="hex digits"):
        RunSecret.load(bad)


def test_frames_on_made_up_keys_never_lock_a_process_out_of_its_own_keys(monkeypatch) -> None:
    from ncs.runtime import edge as edge_module

    monkeypatch.setattr(edge_module, "MAX_VERIFIERS", 4)
    secret = RunSecret.generate()
    edge = edge_module.Edge(secret, KEYS, "monitor")
    junk = encode(MEASUREMENT)
    made_up = [KEYS.robot(robot).uplink_tx for robot in range(1, 40)] + [KEYS.status(f"plant-w{i}") for i in range(40)]
    for key in made_up:  # as an outsider can: keys that name a writer, frames without the run's key
        assert not edge.admit(key, len(junk), junk, bytes(ATTACHMENT_BYTES))
    assert edge.rejections.by_cause["auth"] == len(made_up)

    signers: dict[str, Signer] = {}

    def signed(key: str, writer: str, frame: bytes = junk) -> tuple[str, int, bytes, bytes]:
        signer = signers.setdefault(key, Signer(secret, key, writer, time.time_ns))  # the edge's clock
        return key, len(frame), frame, signer.sign(frame)

    genuine = signed(KEYS.status("plant"), "plant")
    assert edge.admit(*genuine)
    assert not edge.admit(*genuine)  # the first frame on a key already opens its replay window
    assert edge.rejections.by_cause["replay"] == 1
    for key, writer in ((ROBOT.uplink_tx, "plant"), (ROBOT.downlink_tx, "controller"), (ROBOT.uplink_rx, "relay")):
        assert edge.admit(*signed(key, writer))
    # Only the run's own writers can fill the table; one key beyond it is refused, and counted.
    error = edge.check(*signed(ROBOT.downlink_rx, "relay"))
    assert error is not None and error.cause == "key"
    assert str(error) == f"expected at most 4 keys with authentic frames, got one more: {ROBOT.downlink_rx}"
    assert edge.admit(*signed(KEYS.status("plant"), "plant", b"later"))  # the keys in the table still verify


def test_the_verifier_table_holds_every_key_of_the_largest_fleet() -> None:
    from ncs.config.fleet import MAX_ROBOTS
    from ncs.network.keys import robot_keys_written_by
    from ncs.runtime.edge import MAX_VERIFIERS

    per_robot = sum(len(robot_keys_written_by(role)) for role in ("plant", "controller", "relay"))
    assert per_robot * MAX_ROBOTS + len(("command", "status", "monitor")) * 8 <= MAX_VERIFIERS


class _HugeAttachment:
    """Zenoh's ZBytes as far as the edge sees it: a length, and a copy it must not make."""

    def __len__(self) -> int:
        return 16 << 20

    def to_bytes(self) -> bytes:
        raise AssertionError("the edge copied a 16 MiB attachment out of Zenoh")


def test_an_attachment_of_the_wrong_length_is_refused_before_it_is_copied() -> None:
    from ncs.runtime.edge import Edge

    edge = Edge(RunSecret.generate(), KEYS, "monitor")
    frame = encode(MEASUREMENT)
    error = edge.check(ROBOT.uplink_tx, len(frame), frame, _HugeAttachment())
    assert error is not None and error.cause == "auth"
    assert str(error) == f"expected an attachment of {ATTACHMENT_BYTES} bytes, got {16 << 20}"


def test_a_refused_frame_leaves_nothing_for_the_garbage_collector() -> None:
    """A refusal must free the frame at once: a reference cycle (the error's traceback reaching the
    frame that holds the error) kept every refused frame alive until a gc pass."""
    import gc

    from ncs.runtime.edge import Edge

    secret = RunSecret.generate()
    edge = Edge(secret, KEYS, "monitor")
    frame = encode(MEASUREMENT)
    forged = b"\x01" + bytes(ATTACHMENT_BYTES - 1)  # well formed, but not signed with the run's key
    replayed = Signer(secret, ROBOT.uplink_tx, "plant", time.time_ns).sign(frame)
    assert edge.admit(ROBOT.uplink_tx, len(frame), frame, replayed)
    gc.collect()
    gc.disable()
    try:
        for attachment in [forged, None, replayed] * 20:  # auth, auth, replay
            assert not edge.admit(ROBOT.uplink_tx, len(frame), frame, attachment)
        assert gc.collect() == 0
    finally:
        gc.enable()
    assert {cause: n for cause, n in edge.rejections.by_cause.items() if n} == {"auth": 40, "replay": 20}


@pytest.mark.parametrize("secret", [None, RunSecret.generate()], ids=["insecure", "authenticated"])
@pytest.mark.parametrize(("key", "size", "refused"), [
    (ROBOT.uplink_tx, 512, False), (ROBOT.uplink_tx, 513, True), (ROBOT.uplink_tx, 20_000, True),
    (KEYS.status("plant"), 64 * 1024, False), (KEYS.status("plant"), 64 * 1024 + 1, True),
])
def test_the_edge_bounds_each_keys_frames_with_or_without_authentication(secret, key: str, size: int,
                                                                          refused: bool) -> None:
    """512 B for a data or lockstep frame, 64 KiB for a status report, the bound included; checked
    before anything else, so a frame past it is refused for its size even when it is not signed."""
    from ncs.runtime.edge import Edge

    error = Edge(secret, KEYS, "monitor").check(key, size, bytes(size), None)
    if refused:
        assert error is not None and error.cause == "size"
        assert str(error) == f"expected at most {512 if size < 30_000 else 64 * 1024} bytes, got {size}"
    elif secret is None:
        assert error is None
    else:
        assert error is not None and error.cause == "auth"  # within bounds: on to the MAC, which it lacks


def test_rejections_name_256_keys_and_count_the_rest_as_other() -> None:
    from ncs.runtime.edge import Rejections

    rejections = Rejections(KEYS)
    for robot in range(300):
        rejections.count(KEYS.robot(robot).uplink_tx, "auth")
    report = rejections.report()
    named = {key: causes for key, causes in report["by_key"].items() if key != "other"}
    assert len(named) == 256 and all(causes == {"auth": 1} for causes in named.values())
    assert report["by_key"]["other"] == {"auth": 300 - 256}
    assert report["auth"] == report["total"] == 300
