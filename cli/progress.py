"""Rich progress bars for long commands, silent when stdout is not a terminal."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

from rich.console import Console

from scenario.config import ScenarioConfig

#: Redrawing on every sample would cost more than the sample; a few hundred redraws a run suffice.
UPDATE_EVERY_SAMPLES = 50


@contextlib.contextmanager
def simulation_progress(config: ScenarioConfig, console: Console, enabled: bool
                        ) -> Iterator[Callable[[float, int], None] | None]:
    """A callback (simulated time s, events so far) that drives a bar, or None when disabled.

    The in-process link is ideal, so the messages on the wire are two per event (a
    measurement up, a command down).
    """
    if not enabled or not console.is_terminal:
        yield None
        return
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                  TextColumn("t = {task.fields[t]:.2f} s  events {task.fields[events]}  "
                             "messages {task.fields[messages]}"),
                  TimeElapsedColumn(), console=console, transient=True) as bar:
        task = bar.add_task(f"simulate {config.trigger.kind}", total=config.duration, t=0.0, events=0,
                            messages=0)
        seen = 0

        def update(t: float, events: int) -> None:
            nonlocal seen
            seen += 1
            if seen % UPDATE_EVERY_SAMPLES == 0 or t >= config.duration - 0.5 * config.dt:
                bar.update(task, completed=t, t=t, events=events, messages=2 * events)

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
