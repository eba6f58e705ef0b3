"""Bulk MCAP I/O: kinlog.io against the bare mcap-protobuf writer and mcap reader (issue 2).

A 5-sensor x 1500-frame x 25-joint raw session (7,500 BodyFrame messages). kinlog's numbers
include everything a stage pays: arrays -> messages -> file (McapOut.write_raw, provenance)
and file -> messages -> padded arrays (read_raw). The bare numbers are the libraries alone on
the same, already built messages: ``mcap_protobuf.writer.Writer.write_message`` for each, and
``mcap.reader.make_reader(..., decoder_factories=[DecoderFactory()]).iter_decoded_messages()``
(decoded, no arrays). Target: kinlog within 1.5x of the bare library, each way.

    python benchmarks/bench_io.py
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import best_of, synthetic_raws, table, verdict  # noqa: E402

TARGET = 1.5


def main(quiet: bool = False) -> list[dict]:
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory
    from mcap_protobuf.writer import Writer

    from kinlog.io import McapOut, Provenance, codec, read_raw

    raws = synthetic_raws()
    from kinlog.schemas import kinlog_pb2 as pb

    # the bare side gets the same messages as ready-built protobuf objects
    msgs = {s: [(t, pb.BodyFrame.FromString(d)) for t, d in codec.encode_raw(r)] for s, r in raws.items()}
    n_msgs = sum(len(m) for m in msgs.values())
    tmp = Path(tempfile.mkdtemp(prefix="kinlog-bench-io-"))
    k_path, b_path = tmp / "kinlog.mcap", tmp / "bare.mcap"

    def kinlog_write() -> None:
        if k_path.exists():
            k_path.unlink()
        with McapOut(k_path, Provenance("bench", "bench"), overwrite=True) as out:
            for r in raws.values():
                out.write_raw(r)

    def bare_write() -> None:
        with open(b_path, "wb") as fh:
            w = Writer(fh)
            for s, items in msgs.items():
                topic = codec.raw_topic(s)
                for t, m in items:
                    w.write_message(topic, m, log_time=t, publish_time=t)
            w.finish()

    def kinlog_read() -> dict:
        return read_raw(k_path)

    def bare_read() -> int:
        n = 0
        with open(b_path, "rb") as fh:
            for _ in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                n += 1
        return n

    def encode_only() -> None:
        for r in raws.values():
            codec.encode_raw(r)

    def decode_only() -> None:
        from kinlog.io import Recording

        rec = Recording(k_path)
        topics = [codec.raw_topic(s) for s in raws]
        got = rec.raw_messages(topics)
        for s in raws:
            codec.decode_raw(s, got[codec.raw_topic(s)])

    kw, _ = best_of(kinlog_write)
    bw, _ = best_of(bare_write)
    kr, arrays = best_of(kinlog_read)
    br, n_read = best_of(bare_read)
    assert n_read == n_msgs and set(arrays) == set(raws)
    enc, _ = best_of(encode_only)
    t_dec, _ = best_of(decode_only)
    rows = [
        {"what": "write", "kinlog_s": kw, "bare_s": bw, "ratio": kw / bw},
        {"what": "read", "kinlog_s": kr, "bare_s": br, "ratio": kr / br},
        {"what": "write+read", "kinlog_s": kw + kr, "bare_s": bw + br, "ratio": (kw + kr) / (bw + br)},
    ]
    for r in rows:
        r["verdict"] = verdict(r["ratio"], TARGET, "x")
    if not quiet:
        print(f"bench_io: 5 sensors x 1500 frames x 25 joints = {n_msgs} messages, "
              f"{k_path.stat().st_size / 1e6:.1f} MB (kinlog) / {b_path.stat().st_size / 1e6:.1f} MB (bare)")
        print(table([(r["what"], f"{r['kinlog_s'] * 1e3:.1f} ms", f"{r['bare_s'] * 1e3:.1f} ms",
                      f"{r['ratio']:.2f}x", r["verdict"]) for r in rows],
                    ("", "kinlog.io", "bare mcap-protobuf", "ratio", "target <= 1.5x")))
        print(f"where kinlog's time goes: arrays -> messages (codec.encode_raw) {enc * 1e3:.1f} ms of the write; "
              f"read + decode + arrays (Recording.messages + codec.decode_raw) {t_dec * 1e3:.1f} ms of the read")
    for p in (k_path, b_path):
        p.unlink(missing_ok=True)
    tmp.rmdir()
    return [{"bench": "io", "case": r["what"], "seconds": r["kinlog_s"], "ratio": r["ratio"],
             "target": f"<= {TARGET}x", "ok": r["ratio"] <= TARGET} for r in rows]


if __name__ == "__main__":
    main()
