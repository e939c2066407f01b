"""How long a run may be: the trace is held in memory, so the longest duration depends on it.

A run keeps its trace in memory (20 floats per sample in :class:`~ncs.loop.trace.Trace`) and,
when it writes a run directory, reads ``trace.csv`` (or the plant's and controller's CSVs)
back: parsing the text takes about 3 kB per sample at its peak (measured: 200 001 samples
took 0.6 GB). :data:`BYTES_PER_SAMPLE` rounds that up, and :func:`check_run_size` refuses a
scenario whose samples would not fit in the memory available now (``MemAvailable`` of
``/proc/meminfo``), before anything runs or is written. With 8 GB free that is about
2 million samples: 20 000 s (5.6 h) at dt = 0.01 s.
"""

from __future__ import annotations

import os

from ncs.config.scenario import ScenarioConfig
from ncs.core.errors import ConfigError

#: Peak memory of a run per sample (B), reading its trace back from CSV included.
BYTES_PER_SAMPLE = 4096
#: Where the memory available is unknown: assume this much (B).
FALLBACK_MEMORY = 2 * 1024**3


def available_memory() -> int:
    """Memory available to a new process now (B): MemAvailable, else free pages, else 2 GiB."""
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return FALLBACK_MEMORY


def max_samples(memory: int | None = None) -> int:
    """The most samples a run may have with ``memory`` bytes available (now, by default)."""
    return max(1, (available_memory() if memory is None else memory) // BYTES_PER_SAMPLE)


def check_run_size(config: ScenarioConfig, memory: int | None = None) -> None:
    """Refuse a scenario whose trace would not fit in memory, naming --duration and the longest that fits."""
    limit = max_samples(memory)
    if config.n_samples <= limit:
        return
    free = available_memory() if memory is None else memory
    longest = (limit - 1) * config.dt
    raise ConfigError(
        f"--duration (duration): expected at most {longest:.6g} s at dt = {config.dt:g} s here "
        f"({limit} samples: a run needs about {BYTES_PER_SAMPLE // 1024} kB of memory per sample and "
        f"{free / 1024**3:.1f} GB are available), got {config.duration:g} s ({config.n_samples} samples)")
