"""Re-align task: another cleaning of a session -> an aligned file, with the session's own
calibrations (transforms and clocks) taken from its ``aligned.mcap`` instead of estimated.

The paper's AWF baseline (no outlier removal) is ``clean.initial.mcap`` (the passthrough clean)
re-aligned this way, so it differs from RO+AWF only in the outlier removal and nothing is
re-estimated from outlier-laden data.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from kinlog.io import McapOut, Provenance, Recording, input_record, read_calibrations, read_skeletons, session_id_of
from kinlog.stages.align import AlignParams, align_session
from kinlog.stages.align.chunked import ChunkedAlign
from kinlog.tasks.align import write_aligned_channels
from kinlog.tasks.align_chunked import align_in_chunks, wants_chunks


def run_realign(clean_path: str | Path, out_path: str | Path, params: AlignParams | None = None, *,
                calibrations_path: str | Path, rrd_path: str | Path | None = None,
                pipeline: str = "") -> dict[str, Any]:
    """Align ``clean_path``'s ``/clean/<sensor>/body`` with the calibrations (and clocks) of
    ``calibrations_path`` (an ``aligned.mcap`` of the same session); write ``/aligned/<sensor>/body``
    and ``/calibration/<sensor>`` to ``out_path``. Both inputs are recorded in its provenance
    (stage ``align``). ``rrd_path`` is accepted for the runner's sake and not written.

    Raises InputError/SchemaError for an unreadable input, ParameterError/StageError from the
    align stage.
    """
    del rrd_path  # an intermediate file of the report's baselines: no viewer log
    params = params or AlignParams()
    rec = Recording(clean_path)
    prov = rec.provenance
    session_id = session_id_of(prov, rec.path)
    cal_rec = Recording(calibrations_path)
    inputs = (input_record(clean_path, prov.stage if prov else ""),
              input_record(calibrations_path, cal_rec.provenance.stage if cal_rec.provenance else ""))
    if wants_chunks(rec, params):  # a long session: chunk by chunk, the same values
        def provenance_of(ca: ChunkedAlign) -> Provenance:
            return Provenance("align", session_id, params=dataclasses.asdict(params), pipeline=pipeline,
                              inputs=inputs, resolved={"reference": ca.reference, "calibrations": "given"})

        return align_in_chunks(rec, out_path, params, provenance_of, calibrations=read_calibrations(cal_rec),
                               use_calibration_clocks=True)[1]
    res = align_session(read_skeletons(rec, "clean"), params, calibrations=read_calibrations(cal_rec),
                        use_calibration_clocks=True)
    provenance = Provenance("align", session_id, params=dataclasses.asdict(params), pipeline=pipeline,
                            inputs=inputs, resolved={"reference": res.reference, "calibrations": "given"})
    summary = dict(res.summary)
    with McapOut(out_path, provenance) as out:
        write_aligned_channels(out, res)
        out.add_summary("align", summary)
    return summary
