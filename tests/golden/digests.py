"""Golden digests: SHA-256 of every trace column and of the counters, for a fixed set of runs.

They were recorded before the restructuring of issue 10 (``digests.json`` beside this file)
and prove that behaviour did not change to the bit: ``tests/test_golden.py`` recomputes them,
in process for every configuration, and through real processes in lockstep for the 18 of
:func:`distributed_cases`.

    python -m tests.golden.digests --write      # record anew (only for an intended change)

The last bits of numpy's vectorized ``exp``, ``tanh`` and friends depend on the instructions
the CPU offers (numpy dispatches to AVX-512 or AVX2 kernels at run time), so a digest holds for
one class of CPU (:func:`cpu_class`). ``digests.json`` keeps one set per class, each recorded by
the pre-restructuring commit e4cb013 on a machine of that class: ``x86_64-avx512`` on the machine
of 2026-12-15, ``x86_64-avx2`` on 2026-12-20 (where today's code gave the same 54 digests). On a
class with no set the test fails, naming it; record one from that commit, never from today's code:

    git worktree add /tmp/golden e4cb013 && cd /tmp/golden && pip install -e . \
        && python -m tests.golden.digests --write   # then copy its set in under the class's name
"""

from __future__ import annotations

import hashlib
import itertools
import json
import platform
import sys
from pathlib import Path

import numpy as np

from ncs.config.loading import load_config
from ncs.loop.simulation import simulate
from ncs.loop.tracefile import merge_trace, read_csv
from ncs.runtime.session import ZenohOptions
from ncs.runtime.supervisor import RunRequest, run_distributed

HERE = Path(__file__).resolve().parent
GOLDEN = HERE / "digests.json"
TRIGGERS = ("lambda", "time", "relative")
LAWS = ("cl_smc", "smc", "kanayama")
DURATION_S = 3.0
SEED = 3
TRACE_COLUMNS = ("t", "q", "q_r", "e", "s", "u", "lam", "transmit", "w_norm", "rho", "v_r", "omega_r")
#: The profiles the digests were recorded for; a profile shipped later (wifi-fleet) is tested on its own.
PROFILES = ("ideal", "lossy-bursty", "lte", "satellite", "wifi-congested", "wifi-good")
LINK_COUNTERS = ("sent", "delivered", "dropped", "duplicated", "reordered", "corrupted", "rejected", "bytes",
                 "in_flight", "bytes_delivered", "drops_by_cause")


def cases() -> list[tuple[str, str, str]]:
    """(trigger, law, profile) for every configuration with a digest."""
    return list(itertools.product(TRIGGERS, LAWS, PROFILES))


def distributed_cases() -> list[tuple[str, str, str]]:
    """The cases run through real processes: three per profile, a Latin square of trigger and law.

    Each profile meets every trigger and every law, and every (trigger, law) pair meets three
    profiles: each pair of the three factors is covered, in 18 runs of the 54 (a distributed run
    costs a second or more of process start-up; the in-process test takes all 54).
    """
    return [(trigger, LAWS[(i + j) % len(LAWS)], profile)
            for j, profile in enumerate(PROFILES) for i, trigger in enumerate(TRIGGERS)]


def case_name(trigger: str, law: str, profile: str) -> str:
    return f"{trigger}-{law}-{profile}"


def case_config(trigger: str, law: str, profile: str):
    # Every value that a later change of default could move is pinned here.
    return load_config(None, [f'trigger.kind="{trigger}"', f'controller.law="{law}"', "controller.epsilon=0.5",
                              f'network.profile="{profile}"', f"duration={DURATION_S!r}"])


def _sha(array: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(array, dtype=np.float64).tobytes()).hexdigest()


def trace_digests(trace) -> dict[str, str]:
    return {name: _sha(getattr(trace, name)) for name in TRACE_COLUMNS}


def counter_digest(links: dict) -> str:
    """The per-link counters (as the relay, or the in-process network, counts them)."""
    plain = {d: {k: links[d][k] for k in LINK_COUNTERS} for d in ("uplink", "downlink")}
    return hashlib.sha256(json.dumps(plain, sort_keys=True).encode()).hexdigest()


def in_process(trigger: str, law: str, profile: str) -> dict[str, str]:
    run = simulate(case_config(trigger, law, profile), SEED)
    return {**trace_digests(run.trace), "links": counter_digest(run.links)}


def distributed(trigger: str, law: str, profile: str, out: Path) -> dict[str, str]:
    config = case_config(trigger, law, profile)
    summary = run_distributed(RunRequest(config, SEED, "lockstep", out, ZenohOptions()))
    trace = merge_trace(read_csv(out / "plant_trace.csv"), read_csv(out / "controller_log.csv"), config)
    links = {d: summary["links"][d]["relay"] for d in ("uplink", "downlink")}
    return {**trace_digests(trace), "links": counter_digest(links)}


def cpu_class() -> str:
    """The machine and the widest vector instructions numpy's kernels use here, e.g. ``x86_64-avx2``."""
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_features__ as features
    machine = platform.machine()
    if features.get("AVX512F") and features.get("AVX512_SKX"):
        return f"{machine}-avx512"
    if features.get("AVX2") and features.get("FMA3"):
        return f"{machine}-avx2"
    return f"{machine}-baseline"


def load_all() -> dict[str, dict[str, dict[str, str]]]:
    """Every CPU class's digests, by class."""
    return json.loads(GOLDEN.read_text())


def load() -> dict[str, dict[str, str]]:
    """This CPU class's digests; AssertionError naming the class where none were recorded."""
    recorded = load_all()
    here = cpu_class()
    assert here in recorded, (f"no golden digests for this CPU class, {here} (recorded: {', '.join(sorted(recorded))});"
                              " record them from the pre-restructuring commit (tests/golden/digests.py)")
    return recorded[here]


def main(argv: list[str]) -> int:
    digests = {case_name(*case): in_process(*case) for case in cases()}
    if "--write" in argv:
        recorded = load_all() if GOLDEN.exists() else {}
        GOLDEN.write_text(json.dumps({**recorded, cpu_class(): digests}, indent=1, sort_keys=True) + "\n")
        print(f"wrote {len(digests)} digests for {cpu_class()} to {GOLDEN}")
        return 0
    golden = load()
    differ = sorted(name for name in digests if digests[name] != golden.get(name))
    print(f"{len(digests) - len(differ)} of {len(digests)} configurations equal their golden digests")
    for name in differ:
        print(f"  differs: {name}")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
