"""McapOut's MCAP writer: kinlog.io.mcap_bulk.BulkWriter against mcap's pure-Python Writer (issue 18).

The same already-encoded messages of one stage file (5 sensors x 1500 frames x 25 joints of
``/clean/<sensor>/body``, 50 s at 30 Hz) written the way McapOut writes them (a chunk per channel
and second of log time, zstd, data and chunk CRCs): the old path (``mcap.writer.Writer``, one
``add_message`` per message) and the bulk one (``BulkWriter.add_messages`` per block). Printed:
CPU seconds (best of ``--repeat``), the ratio, and whether the two files are byte-identical.

    python benchmarks/bench_writer.py
"""

from __future__ import annotations

import argparse
import io
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import synthetic_raws, table  # noqa: E402


def _messages() -> list[tuple[list[int], list[bytes]]]:
    import numpy as np

    from kinlog.io import codec
    from kinlog.types import Skeletons

    out = []
    for s, raw in synthetic_raws().items():
        sk = Skeletons.from_positions(s, raw.t_ns, raw.positions[:, 0], frame=s)
        pairs = codec.encode_skeletons(sk)
        out.append((np.array([t for t, _ in pairs], np.int64), [d for _, d in pairs]))
    return out


def _old(msgs: list, span: int) -> bytes:
    from mcap.writer import CompressionType, Writer

    buf = io.BytesIO()
    w = Writer(buf, chunk_size=1 << 20, compression=CompressionType.ZSTD, enable_data_crcs=True)
    w.start(profile="", library="bench")
    sid = w.register_schema("kinlog.CleanBody", "protobuf", b"schema")
    for k, (times, datas) in enumerate(msgs):
        cid = w.register_channel(f"/clean/kinect{k + 1}/body", "protobuf", sid)
        w.flush()
        t0 = int(times[0])
        for t, d in zip(times.tolist(), datas, strict=True):
            if t - t0 >= span:
                w.flush()
                t0 = t
            w.add_message(channel_id=cid, log_time=t, data=d, publish_time=t)
    w.finish()
    return buf.getvalue()


def _bulk(msgs: list, span: int) -> bytes:
    from kinlog.io.mcap_bulk import BulkWriter, time_cuts

    buf = io.BytesIO()
    w = BulkWriter(buf, chunk_size=1 << 20)
    w.start(profile="", library="bench")
    sid = w.register_schema("kinlog.CleanBody", "protobuf", b"schema")
    for k, (times, datas) in enumerate(msgs):
        cid = w.register_channel(f"/clean/kinect{k + 1}/body", "protobuf", sid)
        w.flush()
        cuts, _ = time_cuts(times, int(times[0]), span)
        w.add_messages(cid, times, datas, flush_before=cuts)  # the last chunk stays open, as in McapOut
    w.finish()
    return buf.getvalue()


def _cpu(fn, *args, repeat: int) -> tuple[float, bytes]:
    best, out = float("inf"), b""
    for _ in range(repeat):
        c0 = time.process_time()
        out = fn(*args)
        best = min(best, time.process_time() - c0)
    return best, out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    msgs = _messages()
    n = sum(len(d) for _, d in msgs)
    old_s, old_b = _cpu(_old, msgs, 1_000_000_000, repeat=args.repeat)
    new_s, new_b = _cpu(_bulk, msgs, 1_000_000_000, repeat=args.repeat)
    print(table([["mcap Writer (old path)", f"{old_s:.3f}", f"{old_s / n * 1e6:.1f}", "1.00"],
                 ["BulkWriter", f"{new_s:.3f}", f"{new_s / n * 1e6:.1f}", f"{old_s / new_s:.1f}x faster"]],
                ["writer", "CPU s", "us/message", "ratio"]))
    print(f"{n} messages, {len(new_b)} bytes; files byte-identical: {new_b == old_b}")


if __name__ == "__main__":
    main()
