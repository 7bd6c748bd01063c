"""``lobench`` commands that need only lo_core (no server, database or queue).

Each command lives in its own module and registers itself on :data:`app`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

import typer

app = typer.Typer(
    name="lobench",
    help="lo-bench: ablation benchmarks for LiDAR odometry building blocks.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # help as Markdown: a docstring's lines join into paragraphs, never broken mid-sentence at 80 columns
    rich_markup_mode="markdown",
)


def fail(message: str, code: int = 2) -> None:
    """Print one clear error line to stderr and exit non-zero."""
    typer.secho(f"error: {message}", err=True, fg=typer.colors.RED)
    raise typer.Exit(code)


@contextmanager
def scan_progress(description: str, total: int, disable: bool = False) -> Iterator[Callable[[int, int], None]]:
    """A progress bar in scans/s; yields the ``progress(done, total)`` callback the jobs take."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
               TextColumn("{task.fields[rate]} scans/s"), TimeRemainingColumn())
    with Progress(*columns, disable=disable) as progress:
        task = progress.add_task(description, total=total, rate="-")

        def advance(done: int, _total: int) -> None:
            elapsed = progress.tasks[0].elapsed or 1e-9
            progress.update(task, completed=done, rate=f"{done / elapsed:.1f}")

        yield advance


def echo_json(data: dict) -> None:
    """Print one JSON object; NaN (e.g. no complete RTE window) becomes null, as JSON has no NaN."""
    import json
    import math

    plain = {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in data.items()}
    typer.echo(json.dumps(plain, allow_nan=False))


def _register_commands() -> None:
    from lo_core.cli import datasets, evaluate, inspect, odometry, pipelines, simulate  # noqa: F401  (registration side effect)


_register_commands()
