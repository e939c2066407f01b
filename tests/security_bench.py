"""The cost of authentication per frame: ``python -m tests.security_bench`` (docs/security.md, "Cost")."""

from __future__ import annotations

import time
import timeit

from ncs.network.auth import ATTACHMENT_BYTES, RunSecret, Signer
from ncs.network.keys import RunKeys
from ncs.network.wire import Command, Measurement, decode, encode
from ncs.runtime.edge import Edge

WALL = 1_797_000_000_000_000_000
N = 100_000


def main() -> None:
    secret, keys = RunSecret.generate(), RunKeys("bench")
    robot = keys.robot(0)
    cases = (("Measurement", Measurement(0, 1234, 2345, 23.45, 23.45, WALL, (0.1, -0.2, 0.3), (0.0, 0.5, -0.5), True,
                                         0.4, 0.1, -0.01, (0.3, -0.2)), robot.uplink_tx, "plant"),
             ("Command", Command(0, 1234, 1234, 2345, 23.45, 23.45, WALL, WALL, (0.5, -1.0)), robot.downlink_tx,
              "controller"))
    for name, message, key, writer in cases:
        frame = encode(message)
        signer = Signer(secret, key, writer, time.time_ns)
        enc = timeit.timeit(lambda m=message: encode(m), number=N) / N * 1e6
        kind = type(message)
        dec = timeit.timeit(lambda f=frame, t=kind: decode(f, t), number=N) / N * 1e6
        sign = timeit.timeit(lambda f=frame, s=signer: s.sign(f), number=N) / N * 1e6
        tags = iter([Signer(secret, key, writer, time.time_ns).sign(frame) for _ in range(N)])
        edge = Edge(secret, keys, "relay")
        admit = timeit.timeit(lambda f=frame, k=key, e=edge, t=tags: e.admit(k, len(f), f, next(t)), number=N) / N * 1e6
        ratio = (len(frame) + ATTACHMENT_BYTES) / len(frame)
        print(f"{name}: {len(frame)} B + {ATTACHMENT_BYTES} B attachment (x{ratio:.2f} on the link); "
              f"encode {enc:.2f} us, decode {dec:.2f} us, sign {sign:.2f} us, admit {admit:.2f} us; "
              f"with/without authentication x{(enc + sign + admit + dec) / (enc + dec):.2f}")


if __name__ == "__main__":
    main()
