"""The ``kinlog`` command: a thin typer app. Each command module validates its options and
calls one library function; errors from kinlog become one ``error: ...`` line and exit 1."""

from __future__ import annotations

import logging
import sys
from types import ModuleType

import typer

from kinlog.cli import interrupt
from kinlog.cli._coercion import convert_without_pydantic
from kinlog.errors import KinlogError


def command_modules() -> tuple[ModuleType, ...]:
    """The command modules, each defining ``register(app)``; the order is that of ``kinlog --help``.
    Imported here, not by name strings, so the import contract (pyproject.toml) sees them; each
    imports its heavy modules where its command runs."""
    from kinlog.cli import align, calibrate, capture, clean, export, fuse, importers, info, merge, report, run, simulate

    return (info, simulate, importers, merge, capture, clean, align, fuse, report, run, export, calibrate)


app = typer.Typer(
    name="kinlog",
    help="Multi-Kinect skeleton cleaning, alignment and fusion over MCAP recordings.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root() -> None:
    """Multi-Kinect skeleton cleaning, alignment and fusion over MCAP recordings."""


def _load() -> None:
    for module in command_modules():
        module.register(app)


def main() -> None:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s: %(message)s")
    previous = interrupt.install()
    try:
        _load()
        command = typer.main.get_command(app)
        convert_without_pydantic(command)  # str and Path values need no pydantic (kinlog.cli._coercion)
        rv = command(standalone_mode=False)
    except interrupt.Interrupted as err:
        typer.echo(interrupt.message(err, " ".join(sys.argv[1:2])), err=True)
        raise SystemExit(err.exit_code) from None
    except KinlogError as err:
        typer.echo(f"error: {' '.join(str(err).splitlines())}", err=True)  # one line, whatever it quotes
        raise SystemExit(1) from None
    except typer.Exit as ex:
        raise SystemExit(ex.exit_code) from None
    except typer.Abort:
        typer.echo("error: aborted", err=True)
        raise SystemExit(1) from None
    except OSError as err:  # a write the io layer did not see coming (disk full, ...): still one line
        where = f"{err.filename}: " if err.filename else ""
        typer.echo(f"error: {where}{err.strerror or err}", err=True)
        raise SystemExit(1) from None
    except Exception as err:
        # usage errors of typer's bundled click: show them as click would, without a traceback
        show = getattr(err, "show", None)
        if callable(show) and hasattr(err, "exit_code"):
            show()
            raise SystemExit(err.exit_code) from None
        raise
    finally:
        interrupt.restore(previous)
    if isinstance(rv, int) and rv:  # typer's Exit(code) comes back as the return value
        raise SystemExit(rv)
