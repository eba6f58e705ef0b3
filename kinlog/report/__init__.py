"""Session reports: the paper's tables and figures for any session (see docs/report.md).

``write_report(session_dir)`` writes ``report.json``, ``report.md``, the PNG figures and
``report.rrd`` into the session folder; ``build_report`` computes without writing.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from kinlog.report.build import METHODS, Report, build_report

__all__ = ["METHODS", "Report", "build_report", "write_report"]

REPORT_JSON = "report.json"
REPORT_MD = "report.md"
REPORT_RRD = "report.rrd"
CHUNK_S = 120.0  # = ReportOptions.chunk_s's default (kinlog.pipeline.config)


def write_report(session_dir: str | Path, *, figures: bool = True, rrd: bool = True, pipeline: str = "",
                 reference: Any = None, reference_options: Any = None, chunk_s: float = CHUNK_S,
                 workers: int | None = None) -> dict[str, Any]:
    """Compute the report of ``session_dir`` and write its files there.

    ``reference`` / ``reference_options`` / ``chunk_s`` / ``workers``: see ``build_report`` and
    ``kinlog.report.reference``.

    Returns a small summary: {"report_json", "report_md", "report_rrd" (or None), "figures":
    [file names], "missing": [what was missing]}.

    Raises:
        InputError: not a session folder / no stage file in it. OutputError: cannot write.
    """
    from kinlog.io.atomic import atomic_write_text
    from kinlog.report.markdown import render_markdown

    sdir = Path(session_dir)
    rep = build_report(sdir, pipeline=pipeline, reference=reference, reference_options=reference_options,
                       chunk_s=chunk_s, workers=workers)
    figs: dict[str, str] = {}
    if figures:
        from kinlog.report.figures import write_figures

        figs = write_figures(rep, sdir)
    atomic_write_text(sdir / REPORT_JSON, json.dumps(rep.data, indent=2, allow_nan=False) + "\n")
    atomic_write_text(sdir / REPORT_MD, render_markdown(rep.data, figs))
    rrd_path = None
    if rrd:
        from kinlog.viz.report import write_report_rrd

        rrd_path = str(write_report_rrd(rep, sdir / REPORT_RRD))
    return {
        "report_json": str(sdir / REPORT_JSON), "report_md": str(sdir / REPORT_MD), "report_rrd": rrd_path,
        "figures": list(figs.values()), "missing": list(rep.data.get("missing", [])),
    }
