"""Fuse whole vs in time chunks: CPU, peak RSS and the chunked-vs-whole difference.

A session's aligned.mcap (``--aligned``; default: a synthetic 5-sensor walking session) is tiled
to each ``--minutes`` length (its copies shifted in time, calibrations kept), then every
``--methods`` fuse task runs in a fresh process with ``chunk_s = 0`` (whole) and
``--chunk-s`` (chunked). Printed per run: CPU s of ``run_fuse`` (``time.process_time``), peak
RSS of the process (MB, after the imports, which the first line gives), and per method the
largest chunked-vs-whole difference of the fused positions (m) with the flags' agreement.

    python benchmarks/bench_fuse_chunks.py --minutes 5 20 --aligned SESSION/aligned.mcap

One run per figure (the machine is shared: nice it); the ratios are from the same invocation.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = r"""
import json, resource, sys, time
from dataclasses import replace
from kinlog.stages.fuse import FuseParams
from kinlog.tasks.fuse import run_fuse
import kinlog.viz.fuse, kinlog.viz.foxglove, kinlog.viz.session, scipy.ndimage  # imported before the figures
try:
    import foxglove_schemas_protobuf.SceneUpdate_pb2
except ImportError:
    pass
src, out, method, chunk_s, rrd = sys.argv[1:6]
base = FuseParams.paper() if method == "awf-paper" else FuseParams(method=method)
p = replace(base, chunk_s=float(chunk_s))
rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
t = time.process_time()
run_fuse(src, out, p, rrd_path=rrd if rrd != "-" else None)
cpu = time.process_time() - t
print(json.dumps({"cpu_s": cpu, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "rss_after_imports_mb": rss0}))
"""


def synth_aligned(path: Path, seconds: float) -> None:
    """A synthetic aligned.mcap (kinlog.testing.aligned.default_mix(5), seed 0)."""
    from kinlog.io import McapOut, Provenance
    from kinlog.testing.aligned import default_mix, synth_session

    ss = synth_session(default_mix(5), n_frames=int(seconds * 30), seed=0)
    with McapOut(path, Provenance("align", "bench-fuse-chunks")) as out:
        for sk in ss.aligned.values():
            out.write_skeletons("aligned", sk)


def tile(src: Path, dst: Path, minutes: float) -> int:
    """``src``'s aligned sensors (and calibrations) repeated, shifted in time, to ``minutes``;
    one copy in memory at a time. Returns the frame count."""
    from kinlog.io import McapOut, Provenance, Recording, read_calibrations, read_skeletons

    rec = Recording(src)
    al = read_skeletons(rec, "aligned")
    cals = read_calibrations(rec)
    t = next(iter(al.values())).t_ns
    period = int(t[-1] - t[0]) + int(round((t[-1] - t[0]) / max(t.size - 1, 1)))
    n = max(1, int(round(minutes * 60e9 / period)))
    prov = rec.provenance or Provenance("align", "bench-fuse-chunks")
    with McapOut(dst, prov) as out:
        for c in cals.values():
            out.write_calibration(c, int(t[0]))
        for sk in al.values():  # a channel's messages in time order: one sensor after the other
            for k in range(n):
                out.write_skeletons("aligned", sk.with_(t_ns=sk.t_ns + k * period))
    return n * t.size


def run(src: Path, out: Path, method: str, chunk_s: float, rrd: bool) -> dict:
    r = subprocess.run([sys.executable, "-c", CHILD, str(src), str(out), method, str(chunk_s),
                        str(out.with_suffix(".rrd")) if rrd else "-"], capture_output=True, text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def difference(whole: Path, chunked: Path) -> tuple[float, bool]:
    """(max |chunked - whole| of the fused positions in m, valid/state/n_sensors equal)."""
    import numpy as np

    from kinlog.io import read_fused

    (a, _, na), (b, _, nb) = read_fused(whole), read_fused(chunked)
    same = bool(np.array_equal(a.valid, b.valid) and np.array_equal(a.state, b.state) and np.array_equal(na, nb))
    d = np.abs(a.positions - b.positions)[a.valid & b.valid]
    return (float(d.max()) if d.size else 0.0), same


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, nargs="+", default=[5.0, 20.0])
    ap.add_argument("--aligned", type=Path, help="aligned.mcap to tile (default: synthetic, 60 s)")
    ap.add_argument("--methods", nargs="+", default=["pairwise-variance", "awf-paper", "average", "kalman"])
    ap.add_argument("--chunk-s", type=float, default=120.0)
    ap.add_argument("--rrd", action="store_true", help="also write fused.rrd (the default step does)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        src = a.aligned
        if src is None:
            src = d / "synth.mcap"
            synth_aligned(src, 60.0)
        for minutes in a.minutes:
            session = d / f"aligned_{minutes:g}min.mcap"
            frames = tile(src, session, minutes)
            print(f"== {minutes:g} min ({frames} frames), chunk_s {a.chunk_s:g}")
            for method in a.methods:
                w = run(session, d / "whole.mcap", method, 0.0, a.rrd)
                c = run(session, d / "chunk.mcap", method, a.chunk_s, a.rrd)
                diff, same = difference(d / "whole.mcap", d / "chunk.mcap")
                grow = [r["peak_rss_mb"] - r["rss_after_imports_mb"] for r in (w, c)]
                print(f"{method:18s} whole  cpu {w['cpu_s']:6.2f} s  peak rss {w['peak_rss_mb']:6.0f} MB | "
                      f"chunked cpu {c['cpu_s']:6.2f} s  peak rss {c['peak_rss_mb']:6.0f} MB | "
                      f"cpu x{c['cpu_s'] / w['cpu_s']:.2f}  rss-over-imports x{grow[1] / max(grow[0], 1):.2f}"
                      f" | max|d| {diff:.2e} m, flags equal {same}")
            print(f"(imports alone: {w['rss_after_imports_mb']:.0f} MB)")


if __name__ == "__main__":
    main()
