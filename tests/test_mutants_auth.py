"""Frame authentication (network/auth.py), written for mutants that survived the mutation run of the two
security modules. Expectations come from the module's docstring (the attachment's layout, what the MAC
covers, the replay window and the freshness bounds) and docs/security.md, not from the code's output.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import pytest

from ncs.core.errors import ConfigError, WireError
from ncs.network.auth import RunSecret, Signer, Verifier
from ncs.network.keys import ROLES, RunKeys

KEY = bytes(range(32))
SECRET = RunSecret(KEY)
UPLINK_TX = RunKeys("m1").robot(0).uplink_tx   # written by the plant
NOW = 1_700_000_000_000_000_000                 # a clock reading, ns since the epoch (2023-11-14)
PLANT, CONTROLLER = ROLES.index("plant"), ROLES.index("controller")


def _clock(value: int):
    return lambda: value


def _attachment(role: int, counter: int, tag: bytes = bytes(16), version: int = 1) -> bytes:
    return bytes((version, role)) + counter.to_bytes(8, "big") + tag


# -- the run key --------------------------------------------------------------------------------
@pytest.mark.parametrize(("key", "exc", "match"), [
    (bytes(31), ConfigError, r"^run key: expected 32 bytes$"),
    (bytes(33), ConfigError, r"^run key: expected 32 bytes$"),
    (bytearray(32), ConfigError, r"^run key: expected 32 bytes$"),   # the right length, but not bytes
    ("00" * 16, ConfigError, r"^run key: expected 32 bytes$"),
], ids=["31-bytes", "33-bytes", "bytearray", "str"])
def test_a_run_key_is_exactly_32_bytes(key, exc, match) -> None:
    with pytest.raises(exc, match=match):
        RunSecret(key)


def test_the_repr_of_a_run_key_names_its_class_and_hides_the_key() -> None:
    text = repr(SECRET)
    assert text == f"{type(SECRET).__name__}(<hidden>)"
    assert KEY.hex() not in text


def test_a_key_file_with_a_non_ascii_character_is_not_a_key_file(tmp_path: Path) -> None:
    # save writes 64 hex digits and a newline, ASCII only. A file with a non-break space after the digits
    # (U+00A0, two bytes in UTF-8) is not one: read as ASCII the bytes are replaced, and the text is refused.
    path = tmp_path / "run.key"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as handle:
        handle.write(KEY.hex().encode() + "\u00a0\n".encode("utf-8"))
    with pytest.raises(ConfigError, match=r"^--key-file: expected 64 hex digits in .*run\.key "
                                          r"\(ncs keygen writes one\)$"):
        RunSecret.load(path)


def test_a_key_file_written_by_save_loads_the_same_key(tmp_path: Path) -> None:
    SECRET.save(tmp_path / "run.key")
    assert (tmp_path / "run.key").read_text() == KEY.hex() + "\n"
    assert RunSecret.load(tmp_path / "run.key").key == KEY


# -- the attachment, by the docstring's definition -------------------------------------------------
def test_the_attachment_is_version_role_counter_and_the_keyed_blake2b_tag_over_key_header_and_payload() -> None:
    payload = b"\x01measurement\xff"
    attachment = Signer(SECRET, UPLINK_TX, "plant", _clock(NOW)).sign(payload)
    header = bytes((1, PLANT)) + NOW.to_bytes(8, "big")
    encoded = UPLINK_TX.encode()
    # BLAKE2b-128 keyed with the run key, personalised "ncs-frame-v1", over the length-prefixed key
    # expression (2 bytes, big-endian), the 10-byte header and the payload: the wire format every
    # process of a run (on any host, of any build) must agree on.
    mac = hashlib.blake2b(key=KEY, digest_size=16, person=b"ncs-frame-v1")
    mac.update(len(encoded).to_bytes(2, "big") + encoded + header + payload)
    assert attachment == header + mac.digest()
    assert len(attachment) == 26


def test_the_counter_is_the_clock_made_strictly_increasing_from_its_first_reading() -> None:
    signer = Signer(SECRET, UPLINK_TX, "plant", _clock(1))    # a clock stuck at 1 ns
    counters = [int.from_bytes(signer.sign(b"x")[2:10], "big") for _ in range(3)]
    assert counters == [1, 2, 3]


# -- what a verifier refuses, and under which cause --------------------------------------------------
def _signed(payload: bytes, role: str = "plant", counter: int = NOW) -> bytes:
    return Signer(SECRET, UPLINK_TX, role, _clock(counter)).sign(payload)


@pytest.mark.parametrize(("attachment", "cause", "match"), [
    (None, "auth", r"^expected an authenticated frame, got no valid attachment$"),
    (_signed(b"frame")[:25], "auth", r"^expected an authenticated frame, got no valid attachment$"),
    (_signed(b"frame") + b"\x00", "auth", r"^expected an authenticated frame, got no valid attachment$"),
    (_attachment(CONTROLLER, NOW)[:25], "auth", r"^expected an authenticated frame, got no valid attachment$"),
    (bytes((2,)) + _signed(b"frame")[1:], "auth", r"^expected an authenticated frame, got no valid attachment$"),
    (_signed(b"frame", role="controller"), "key",
     r"^expected a frame written by the plant, got one by controller$"),
    (_attachment(len(ROLES), NOW), "key", r"^expected a frame written by the plant, got one by an unknown role$"),
    (_attachment(255, 0), "key", r"^expected a frame written by the plant, got one by an unknown role$"),
    (_attachment(PLANT, NOW), "auth", r"^expected an authenticated frame, got a tag that does not verify$"),
    (_signed(b"another frame"), "auth", r"^expected an authenticated frame, got a tag that does not verify$"),
], ids=["none", "25-bytes", "27-bytes", "25-bytes-other-role", "version-2", "controller", "role-5", "role-255",
        "zero-tag", "tag-of-another-frame"])
def test_a_verifier_refuses_a_frame_not_authentic_by_cause(attachment, cause, match) -> None:
    verifier = Verifier(SECRET, UPLINK_TX, "plant", _clock(NOW))
    with pytest.raises(WireError, match=match) as caught:
        verifier.authenticate(b"frame", attachment)
    assert caught.value.cause == cause


def test_the_verifier_names_its_writer() -> None:
    assert Verifier(SECRET, UPLINK_TX, "plant", _clock(NOW)).writer == "plant"


def test_an_authentic_frame_gives_its_counter() -> None:
    verifier = Verifier(SECRET, UPLINK_TX, "plant", _clock(NOW))
    assert verifier.authenticate(b"frame", _signed(b"frame", counter=NOW - 5)) == NOW - 5


# -- freshness and the replay window -----------------------------------------------------------------
@pytest.mark.parametrize(("offset_ns", "fresh"), [
    (30_000_000_000, True),          # signed exactly FRESH_S = 30 s ago: still accepted
    (30_000_000_001, False),         # 1 ns older: refused
    (-10_000_000_000, True),         # exactly AHEAD_S = 10 s ahead: accepted
    (-10_000_000_001, False),        # 1 ns further ahead: refused
    (0, True),
], ids=["30s-ago", "30s+1ns-ago", "10s-ahead", "10s+1ns-ahead", "now"])
def test_a_frame_is_fresh_from_10_s_ahead_to_30_s_ago_bounds_included(offset_ns: int, fresh: bool) -> None:
    verifier = Verifier(SECRET, UPLINK_TX, "plant", _clock(NOW))
    if fresh:
        verifier.accept(NOW - offset_ns)
    else:
        with pytest.raises(WireError, match=r"^expected a frame signed within the last 30 s, got one signed "
                                            r"-?[0-9.]+ s ago$") as caught:
            verifier.accept(NOW - offset_ns)
        assert caught.value.cause == "replay"


def test_a_counter_accepted_once_is_a_replay_the_second_time() -> None:
    verifier = Verifier(SECRET, UPLINK_TX, "plant", _clock(NOW))
    verifier.check(b"frame", _signed(b"frame"))
    with pytest.raises(WireError, match=r"^expected a new frame, got a replay$") as caught:
        verifier.check(b"frame", _signed(b"frame"))
    assert caught.value.cause == "replay"
