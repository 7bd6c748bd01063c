"""``lobench`` commands that need only lo_core (no server, database or queue).

Each command lives in its own module and registers itself on :data:`app`.
"""

from __future__ import annotations

import typer

app = typer.Typer(
    name="lobench",
    help="lo-bench: ablation benchmarks for LiDAR odometry building blocks.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def fail(message: str, code: int = 2) -> None:
    """Print one clear error line to stderr and exit non-zero."""
    typer.secho(f"error: {message}", err=True, fg=typer.colors.RED)
    raise typer.Exit(code)


def echo_json(data: dict) -> None:
    """Print one JSON object; NaN (e.g. no complete RTE window) becomes null, as JSON has no NaN."""
    import json
    import math

    plain = {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in data.items()}
    typer.echo(json.dumps(plain, allow_nan=False))


def _register_commands() -> None:
    from lo_core.cli import datasets, evaluate, odometry, simulate  # noqa: F401  (registration side effect)


_register_commands()
