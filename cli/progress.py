"""Rich progress bars for long commands, silent when stdout is not a terminal."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

from rich.console import Console

from ncs.config.scenario import ScenarioConfig

#: Redrawing on every sample would cost more than the sample; a few hundred redraws a run suffice.
UPDATE_EVERY_SAMPLES = 50


#: What a loop's bar shows after the bar itself.
LOOP_FIELDS = "t = {task.fields[t]:.2f} s  events {task.fields[events]}  messages {task.fields[messages]}"


@contextlib.contextmanager
def loop_progress(description: str, total: float, console: Console
                  ) -> Iterator[Callable[[float, float, int, int | str], None]]:
    """A bar for one closed-loop run: ``update(completed, t, events, messages)``."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn(LOOP_FIELDS),
                  TimeElapsedColumn(), console=console, transient=True) as bar:
        task = bar.add_task(description, total=total, t=0.0, events=0, messages=0)

        def update(completed: float, t: float, events: int, messages: int | str) -> None:
            bar.update(task, completed=completed, t=t, events=events, messages=messages)

        yield update


@contextlib.contextmanager
def simulation_progress(config: ScenarioConfig, console: Console, enabled: bool
                        ) -> Iterator[Callable[[float, int], None] | None]:
    """A callback (simulated time s, events so far) that drives a bar, or None when disabled.

    Over an ideal network the messages on the wire are two per event (a measurement up, a
    command down); through impairments the sample loop cannot see them, so the bar says "–".
    """
    if not enabled or not console.is_terminal:
        yield None
        return
    ideal = config.network.is_ideal
    with loop_progress(f"simulate {config.trigger.kind}", config.duration, console) as bar:
        seen = 0

        def update(t: float, events: int) -> None:
            nonlocal seen
            seen += 1
            if seen % UPDATE_EVERY_SAMPLES == 0 or t >= config.duration - 0.5 * config.dt:
                bar(t, t, events, 2 * events if ideal else "–")

        yield update


@contextlib.contextmanager
def count_progress(description: str, total: int, console: Console, enabled: bool
                   ) -> Iterator[Callable[[int], None]]:
    """A callback (finished so far) that drives a finished/total bar; a no-op when disabled."""
    if not enabled or not console.is_terminal:
        yield lambda _done: None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=console, transient=True) as bar:
        task = bar.add_task(description, total=total)
        yield lambda done: bar.update(task, completed=done)
