"""The cost of a TLS router with usrpwd and the ACL: ``python -m tests.secure_bench [SECONDS] [REPEATS]``.

The paper's time-triggered run (lockstep, 50 s simulated by default) on loopback (peer to peer,
the default), through a plain TCP router (``ncs router --listen tcp/...``, every process a
client) and through the TLS router of ``ncs secure-config`` (mutual TLS, usrpwd, ACL), the
three in turn, REPEATS times; prints each run's wall time and the ratios to loopback, and
checks that the counts agree (docs/security.md, "Zenoh-level security").
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

from ncs.config.loading import load_config
from ncs.runtime.secure import SecureRequest, write_secure_config
from ncs.runtime.session import ZenohOptions, free_port
from ncs.runtime.supervisor import RunRequest, run_distributed


def _router(*args: str) -> subprocess.Popen:
    router = subprocess.Popen([sys.executable, "-m", "ncs.cli.app", "router", *args], stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True, env={**os.environ, "COLUMNS": "300"})
    line = router.stdout.readline()
    if not line.startswith("router: listening"):
        router.kill()
        raise SystemExit(f"the router did not start: {line.strip()}")
    return router


def main(duration: float = 50.0, repeats: int = 2) -> None:
    config = load_config(overrides=[f"duration={duration}", "trigger.kind=time"])
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        tls_port, tcp_port = free_port(), free_port()
        secure = root / "secure"
        write_secure_config(SecureRequest(secure, f"tls/127.0.0.1:{tls_port}", f"tls/127.0.0.1:{tls_port}"))
        routers = [_router("--zenoh-config", str(secure / "router.json5")),
                   _router("--listen", f"tcp/127.0.0.1:{tcp_port}")]
        setups = {"loopback": ZenohOptions(),
                  "tcp router": ZenohOptions("client", (f"tcp/127.0.0.1:{tcp_port}",)),
                  "tls router": ZenohOptions(config_file=str(secure / "{role}.json5"))}
        walls: dict[str, list[float]] = {name: [] for name in setups}
        counts: dict[str, object] = {}
        try:
            for i in range(repeats):
                for name, options in setups.items():
                    summary = run_distributed(RunRequest(config, 0, "lockstep", root / f"{name}-{i}".replace(" ", "-"),
                                                         options))
                    walls[name].append(summary["wall_s"])
                    counts.setdefault(name, (summary["n_updates"], summary["links"], summary["iae_ss"]))
                    print(f"{name}: {summary['wall_s']:.2f} s wall, {summary['n_updates']} updates", flush=True)
        finally:
            for router in routers:
                router.terminate()
                router.wait()
    base = walls["loopback"]
    for name, values in walls.items():
        ratios = ", ".join(f"x{v / b:.2f}" for v, b in zip(values, base, strict=True))
        print(f"{name}: {', '.join(f'{v:.2f}' for v in values)} s; to loopback {ratios}")
    same = len({repr(c) for c in counts.values()}) == 1
    print("counts and IAE_ss: " + ("the same in all three" if same else f"DIFFER: {counts}"))


if __name__ == "__main__":
    main(*(float(sys.argv[1]),) if len(sys.argv) > 1 else (), *(int(sys.argv[2]),) if len(sys.argv) > 2 else ())
