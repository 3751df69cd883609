"""The ``drivers`` command line: the robot-side processes."""

from __future__ import annotations

import typer

app = typer.Typer(
    help="Robot-side processes: the drivers that execute joint commands.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def main() -> None:
    """Robot-side processes: the drivers that execute joint commands."""


@app.command()
def limits() -> None:
    """Print the joint limits the driver enforces (its own copy, independent of the twin).

    Examples:
        drivers limits
    """
    from rich.console import Console
    from rich.table import Table

    from .limits import LARM_LIMITS

    table = Table("joint", "lower [rad]", "upper [rad]", "velocity [rad/s]")
    for j in LARM_LIMITS:
        table.add_row(j.name, f"{j.lower:+.5f}", f"{j.upper:+.5f}", f"{j.velocity:.3f}")
    Console().print(table)


if __name__ == "__main__":
    app()
