"""Command-line values of type ``str`` and ``Path`` converted without pydantic.

typer converts every option and argument value (flags aside) through a pydantic
``TypeAdapter``: importing pydantic and building the adapters is about a fifth of a no-op
``kinlog run`` (issue 18). A ``str`` given as a string and a ``Path`` given as a string need
no pydantic: this gives such parameters a runtime converter that returns exactly what typer's
would (a ``Path`` still goes through typer's own path checks), and hands any other value to
typer's converter. It relies on typer's parameter internals (``_runtime_param``,
``type_descriptor``); with a typer that has none, nothing changes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

try:
    from typer._coercion import RuntimeParam, build_runtime_param
    from typer._param_types import coerce_cli_path

    HAVE_INTERNALS = True
except ImportError:  # pragma: no cover - another typer: its own conversion for everything
    HAVE_INTERNALS = False

_PLAIN = (str, Path, bool)


if HAVE_INTERNALS:

    @dataclass(frozen=True)
    class DirectParam(RuntimeParam):
        """A ``str``, ``Path`` or ``bool`` parameter's conversion: a value of the parameter's
        type (a string for a ``Path``) directly, anything else by typer. (None never gets here:
        ``RuntimeParam.coerce`` returns it; typer builds the converter before it looks, which is
        why a flag left unset, such as ``--help``, imports pydantic.)"""

        def _coerce_value(self, value: Any, param: Any, ctx: Any) -> Any:
            if self.annotation in (str, bool) and type(value) is self.annotation:
                return value
            if self.annotation is Path and isinstance(value, (str, Path)):
                return coerce_cli_path(Path(value), self.parameter_info, path_type=Path, param=param, ctx=ctx)
            return build_runtime_param(param.type_descriptor)._coerce_value(value, param=param, ctx=ctx)


def convert_without_pydantic(command: Any) -> int:
    """Give the plain ``str``/``Path``/``bool`` parameters of ``command`` (a click group or command built
    by ``typer.main.get_command``) and its subcommands the direct conversion; returns how many."""
    if not HAVE_INTERNALS:
        return 0
    done = 0
    for cmd in [command, *getattr(command, "commands", {}).values()]:
        for p in [*getattr(cmd, "params", []), _help_option(cmd)]:
            desc = getattr(p, "type_descriptor", None)
            if desc is None or getattr(p, "_runtime_param", 0) is not None or desc.file_annotation is not None:
                continue
            info = desc.parameter_info
            if desc.annotation in _PLAIN and info.parser is None and info.path_type is None:
                p._runtime_param = DirectParam(annotation=desc.annotation, parameter_info=info)
                done += 1
    return done


def _help_option(cmd: Any) -> Any:
    """The command's ``--help`` option, made now (click makes it on first use and keeps it)."""
    try:
        return cmd.get_help_option(cmd.context_class(cmd, **(cmd.context_settings or {})))
    except Exception:  # noqa: BLE001 - not a typer/click command as this typer builds them: leave it
        return None
