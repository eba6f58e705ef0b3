"""The file names of a session folder (DESIGN.md), shared by the runner's steps and the report.

A leaf module (no imports): the pipeline writes these files, the report reads them. File names
avoid ``+``: ``fused.ro-af.mcap`` is the paper's RO+AF.
"""

from __future__ import annotations

RAW = "raw.mcap"
CLEAN = "clean.mcap"
ALIGNED = "aligned.mcap"
FUSED = "fused.mcap"
REFERENCE = "reference.mcap"  # an external reference skeleton (issue 15), read by the report
REPORT_JSON = "report.json"
# the first pass of a two-pass clean ([clean.cross_view] enabled)
CLEAN_PASS1 = "clean.pass1.mcap"
ALIGNED_PASS1 = "aligned.pass1.mcap"
# the paper's initial data (passthrough clean: the subject only) and its re-alignment with the
# session's own calibrations: the inputs of the AWF baseline
CLEAN_INITIAL = "clean.initial.mcap"
ALIGNED_INITIAL = "aligned.initial.mcap"
# the paper's settings (Section IV.B) -> (fused file, fuse method, its aligned input)
BASELINES: dict[str, tuple[str, str, str]] = {
    "AWF": ("fused.awf.mcap", "awf-paper", ALIGNED_INITIAL),
    "RO+AF": ("fused.ro-af.mcap", "average", ALIGNED),
    "RO+AWF": ("fused.ro-awf.mcap", "awf-paper", ALIGNED),
}
BASELINE_FILES = (CLEAN_INITIAL, ALIGNED_INITIAL, *(f for f, _, _ in BASELINES.values()))
# every file the report reads (hashed when present: a missing baseline is reported missing)
REPORT_INPUTS = (RAW, CLEAN, ALIGNED, FUSED, REFERENCE, *BASELINE_FILES)
