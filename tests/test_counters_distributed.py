"""Every counter of a distributed run's summary against a hand count, in lockstep and in realtime.

The relay replays a scripted fate log (``ncs run --replay-fates``), so what each link does is
known in advance; the delays are wide enough (tens of ms) that the order of arrivals is the
same on the wall clock as in simulated time. Time-triggered, dt = 10 ms, 31 samples
(t = 0 … 0.30 s): measurement m_i is sent at 0.01 i.

    uplink                                        at the controller
    m0          delay 0                           used -> c0
    m1          duplicated, both copies at once   used -> c1; the second copy stale
    m2          delay 155 ms (arrives 0.175)      stale (m8 … m17 used before): reordered
    m3, m6, m7  lost (loss, outage, queue)
    m4          delay 0, one bit flipped          rejected
    m5          delay 85 ms (arrives 0.135)       stale (m8 … m13 used before): reordered
    m8 … m25    delay 0                           used -> c2 … c19 (c_j answers m_{j+6})
                (m9, m10: 4 ms and 2 ms in the rate limiter: queue_delay_ms mean 6/31, max 4)
    m26         delay 100 s                       in flight at the end
    m27 … m30   lost                              (so no command is racing the end of the run)

    downlink                                      at the plant
    c0 (m0)     duplicated, both copies at once   applied; the second copy stale
    c1 (m1)     delay 145 ms (arrives 0.155)      stale (c5, for m11, applied at 0.11): reordered
    c2 (m8)     delay 0, one bit flipped          rejected
    c3 (m9)     lost
    c4 (m10)    delay 65 ms (arrives 0.165)       stale (c5 … c10 applied before): reordered
    c5 … c19    delay 0                           applied (c6: 3 ms in the rate limiter)
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from ncs.network.frame_size import command_size, measurement_size

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parent.parent
N = 31


def fate(index: int, size: int, delays: tuple[float, ...] = (0.0,), cause: str = "",
         corrupt: bool = False, queue: float = 0.0) -> dict:
    return {"index": index, "size": size, "delays": list(delays), "cause": cause,
            "corrupt_bits": [8 * size - 20] if corrupt else [], "queue_delay": queue,
            "duplicated": len(delays) > 1, "reordered": False}


def uplink() -> list[dict]:
    special = {1: {"delays": (0.0, 0.0)}, 2: {"delays": (0.155,)}, 3: {"delays": (), "cause": "loss"},
               4: {"corrupt": True}, 5: {"delays": (0.085,)}, 6: {"delays": (), "cause": "outage"},
               7: {"delays": (), "cause": "queue"}, 26: {"delays": (100.0,)},
               9: {"queue": 0.004}, 10: {"queue": 0.002},  # time in the rate limiter, counted apart
               **{i: {"delays": (), "cause": "loss"} for i in range(27, N)}}
    return [fate(i, measurement_size(0, i, i), **special.get(i, {})) for i in range(N)]


#: The measurement each command answers: m0, m1, then m8 … m25.
ANSWERS = [0, 1, *range(8, 26)]


def downlink() -> list[dict]:
    special = {0: {"delays": (0.0, 0.0)}, 1: {"delays": (0.145,)}, 2: {"corrupt": True},
               3: {"delays": (), "cause": "loss"}, 4: {"delays": (0.065,)}, 6: {"queue": 0.003}}
    return [fate(j, command_size(0, j, m, m), **special.get(j, {})) for j, m in enumerate(ANSWERS)]


def hand_counts() -> dict:
    up = [f["size"] for f in uplink()]
    down = [f["size"] for f in downlink()]
    lost_up = [3, 6, 7, *range(27, N)]
    up_delivered = sum(up) - sum(up[i] for i in lost_up) - up[26] + up[1]  # m26 in flight, m1 twice
    down_delivered = sum(down) - down[3] + down[0]
    return {
        "links": {
            "uplink": {
                "relay": {"sent": N, "delivered": 24, "dropped": 7, "duplicated": 1, "reordered": 2, "corrupted": 1,
                          "rejected": 0, "in_flight": 1, "bytes": sum(up), "bytes_delivered": up_delivered,
                          "drops_by_cause": {"loss": 5, "outage": 1, "queue": 1, "corruption": 1},
                          "queue_delay_ms": {"mean": pytest.approx(6.0 / N, rel=1e-12, abs=0), "max": 4.0}},
                "monitor": {"sent": N, "delivered": 24, "dropped": 7, "bytes": sum(up),
                            "bytes_delivered": up_delivered},
            },
            "downlink": {
                "relay": {"sent": 20, "delivered": 20, "dropped": 1, "duplicated": 1, "reordered": 2, "corrupted": 1,
                          "rejected": 0, "in_flight": 0, "bytes": sum(down), "bytes_delivered": down_delivered,
                          "drops_by_cause": {"loss": 1, "corruption": 1},
                          "queue_delay_ms": {"mean": pytest.approx(3.0 / 20, rel=1e-12, abs=0), "max": 3.0}},
                "monitor": {"sent": 20, "delivered": 20, "dropped": 0, "bytes": sum(down),
                            "bytes_delivered": down_delivered},
            },
        },
        "receivers": {"controller": {"received": 23, "used": 20, "stale": 3, "rejected": 1},
                      "plant": {"received": 19, "applied": 16, "stale": 3, "rejected": 1}},
        "messages": {"uplink": N, "downlink": 20, "total": N + 20},
    }


# Realtime: the scripted delays must fall as in the hand count, to the tens of ms, so it runs by itself.
@pytest.mark.parametrize("clock", [pytest.param("lockstep", marks=pytest.mark.lockstep),
                                   pytest.param("realtime", marks=pytest.mark.alone)])
def test_every_counter_of_a_scripted_distributed_run_equals_the_hand_count(tmp_path: Path, clock: str) -> None:
    fates = tmp_path / "script.json"
    fates.write_text(json.dumps({"uplink": uplink(), "downlink": downlink()}))
    out = tmp_path / "run"
    result = subprocess.run([sys.executable, "-m", "ncs.cli.app", "run", "--json", "--trigger", "time",
                             "--duration", "0.3", "--clock", clock, "--replay-fates", str(fates), "--out", str(out)],
                            cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stdout + result.stderr
    summary = json.loads(result.stdout)
    assert summary["n_samples"] == N and summary["clock"] == clock
    expected = hand_counts()
    assert {k: summary[k] for k in expected} == expected
    # The relay recorded the fates it replayed, as it met them.
    recorded = json.loads((out / "fates.json").read_text())
    assert (recorded["uplink"], recorded["downlink"]) == (uplink(), downlink())
