"""``kinlog report SESSION/``, ``kinlog demo [--out DIR]``, ``kinlog view SESSION/``."""

from __future__ import annotations

import json
import shlex
import subprocess
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.table import Table

from kinlog.errors import InputError, OutputError


def print_tables(data: dict[str, Any], con: Console) -> None:
    """The report's tables (the same as report.md) as rich tables."""
    from kinlog.report.markdown import all_tables

    for t in all_tables(data):
        # wide tables (Table I has 2 columns per sensor) are split into column groups
        step = max(1, (con.width - 30) // 9)
        groups = [list(range(i, min(i + step, len(t.columns)))) for i in range(1, len(t.columns), step)] or [[]]
        for k, cols in enumerate(groups):
            title = t.title + (f" ({k + 1}/{len(groups)})" if len(groups) > 1 else "")
            rt = Table(t.columns[0], *(t.columns[c] for c in cols), title=title, title_justify="left")
            rt.columns[0].no_wrap = True
            for r in t.rows:
                rt.add_row(r[0], *(r[c] for c in cols))
            con.print(rt)
        for n in t.notes:
            con.print(f"  [dim]{n}[/dim]", highlight=False, markup=True)
    for m in data.get("missing") or []:
        con.print(f"[yellow]missing:[/yellow] {m}", highlight=False)


def report(
    session: Path = typer.Argument(..., help="session folder (raw.mcap, clean.mcap, aligned.mcap, fused.mcap)"),
    figures: bool = typer.Option(True, "--figures/--no-figures", help="draw the PNG figures of report.md"),
    rrd: bool = typer.Option(True, "--rrd/--no-rrd", help="write report.rrd"),
    reference_offset_ms: float | None = typer.Option(
        None, "--reference-offset-ms", help="known clock offset of reference.mcap: reference time - fused time, ms "
        "(default: estimated from the gait, within 0.5 s of the recordings' start difference)"),
    reference_transform: Path | None = typer.Option(
        None, "--reference-transform", help="known transform reference frame -> fused frame: a JSON file "
        '{"rotation": 3x3, "translation_m": [x, y, z]} (default: estimated)'),
) -> None:
    """The paper's tables and figures for a session: report.md, report.json, PNGs, report.rrd (and
    the baselines' fused.awf/ro-af/ro-awf.mcap when they are missing or stale)."""
    from kinlog.report import write_report
    from kinlog.report.reference import REFERENCE_FILE, ReferenceOptions, offset_ns_from_ms, read_transform_file

    if not session.is_dir():
        raise InputError(f"{session}: not a session folder")
    if (reference_offset_ms is not None or reference_transform is not None) and not (session / REFERENCE_FILE).exists():
        raise InputError(f"{session}: --reference-offset-ms/--reference-transform given, but there is no "
                         f"{REFERENCE_FILE} (import one with `kinlog import trc|c3d`)")
    opts = ReferenceOptions(
        clock_offset_ns=None if reference_offset_ms is None else offset_ns_from_ms(reference_offset_ms),
        transform=None if reference_transform is None else read_transform_file(reference_transform))
    con = Console()
    from kinlog.pipeline.runner import run_baselines

    run_baselines(session)  # the paper's baselines as files (kinlog.pipeline.steps); fresh ones are kept
    out = write_report(session, figures=figures, rrd=rrd, reference_options=opts)
    print_tables(json.loads(Path(out["report_json"]).read_text(encoding="utf-8")), con)
    con.print(f"wrote {out['report_md']}, {out['report_json']}"
              + (f", {out['report_rrd']}" if out["report_rrd"] else "")
              + "".join(f", {session / f}" for f in out["figures"]), highlight=False)


def demo(
    out: Path | None = typer.Option(None, "--out", help="output folder (new or empty); default ./kinlog-demo-<time>"),
) -> None:
    """Run the default pipeline on the shipped demo recording and show the report."""
    from kinlog.pipeline.demo import run_demo

    con = Console(soft_wrap=True)  # the printed commands must not wrap: they are pasted
    con.print("running the default pipeline on the shipped demo recording ...")
    res = run_demo(out)
    if res.report_json is not None:
        print_tables(json.loads(res.report_json.read_text(encoding="utf-8")), con)
    con.print(f"\n[bold]session folder[/bold]: {res.session_dir}", highlight=False)
    for f in res.files:
        con.print(f"  {f.name}  ({f.stat().st_size / 1e6:.2f} MB)", highlight=False)
    con.print("\nopen the session in the rerun viewer:", highlight=False)
    con.print(f"  kinlog view {shlex.quote(str(res.session_dir))}", highlight=False)
    con.print(f"  (or: {shlex.join(res.view_command)})", highlight=False)


def view(
    session: Path = typer.Argument(..., help="session folder with .rrd files"),
    dry_run: bool = typer.Option(False, "--print", help="only print the viewer command"),
    web: bool = typer.Option(False, "--web", help="serve the bundled web viewer on localhost (no display needed)"),
    web_port: int = typer.Option(9090, "--web-port", help="HTTP port of the web viewer (--web)"),
    grpc_port: int = typer.Option(9876, "--grpc-port", help="port of the gRPC server the web viewer reads (--web)"),
) -> None:
    """Open the session's .rrd files in the rerun viewer, in the session layout.

    Native by default (a viewer window); --web serves the web viewer bundled with rerun-sdk
    from this machine, prints the one URL to open, and runs until Ctrl-C.
    """
    from kinlog.viz.blueprint import BLUEPRINT_FILE, has_display, save_blueprint, session_rrds

    if not session.is_dir():
        raise InputError(f"{session}: not a session folder")
    rrds = session_rrds(session)
    if not rrds:
        raise InputError(f"{session}: no .rrd files (run `kinlog run` or `kinlog report` first)")
    con = Console(soft_wrap=True)  # a command that wraps breaks when pasted
    if web:
        _serve_web(session, web_port, grpc_port, con)
        return
    if dry_run or not has_display():
        from kinlog.viz.session import session_in_folder

        info = session_in_folder(session)
        # --print only prints: the layout file is written when a viewer is really opened
        bp = (session / BLUEPRINT_FILE if dry_run
              else save_blueprint(session / BLUEPRINT_FILE, info.sensors if info else ()))
        shown = shlex.join(["rerun", *map(str, rrds), str(bp)])
        if not dry_run:
            con.print("no display (neither DISPLAY nor WAYLAND_DISPLAY is set). On a machine with a display run:",
                      highlight=False)
        con.print(f"  {shown}", highlight=False)
        if not dry_run:
            con.print("or serve it to a browser from here:", highlight=False)
            con.print(f"  kinlog view --web {shlex.quote(str(session))}", highlight=False)
        return
    from kinlog.viz.blueprint import rerun_executable
    from kinlog.viz.view import check_rrds, open_native

    check_rrds(session)  # a broken .rrd is one error before any viewer starts
    con.print(f"opening {session} in the rerun viewer ({len(rrds)} files)", highlight=False)
    # the viewer listens on rerun's default gRPC port; open_native connects to it and streams
    _start_viewer([rerun_executable()])
    open_native(session, spawn=False)


def _start_viewer(argv: list[str], grace_s: float = 3.0) -> None:
    """Start the viewer (it outlives this command); a viewer that cannot be started or exits
    with an error within ``grace_s`` is an OutputError with its exit status and last words."""
    import tempfile

    with tempfile.TemporaryFile() as err:
        try:
            proc = subprocess.Popen(argv, start_new_session=True, stdout=subprocess.DEVNULL, stderr=err)
        except OSError as ex:
            raise OutputError(f"{argv[0]}: the viewer could not be started ({ex.strerror or ex})") from ex
        try:
            code = proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            return  # running: the viewer is up
        if code != 0:
            err.seek(0)
            last = err.read().decode(errors="replace").strip().splitlines()[-1:] or [""]
            raise OutputError(f"{argv[0]}: the viewer exited with status {code} at start ({last[0][:200]})")


def _serve_web(session: Path, web_port: int, grpc_port: int, con: Console) -> None:
    import signal
    import threading

    from kinlog.viz.view import serve_web

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):  # before streaming: a Ctrl-C then is no traceback
        signal.signal(sig, lambda *_: stop.set())
    served = serve_web(session, web_port=web_port, grpc_port=grpc_port)
    con.print(served.url, highlight=False)
    con.print("(serving the session to the web viewer; Ctrl-C to stop)", style="dim", highlight=False)
    stop.wait()
    served.close()


def register(app: typer.Typer) -> None:
    app.command("report")(report)
    app.command("demo")(demo)
    app.command("view")(view)
