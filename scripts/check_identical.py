"""Check that a code change left kinlog's outputs bit-identical (provenance aside).

Runs fixed sessions through the CLI (the shipped demo with ``default``, two simulated
sessions nobody tuned on, and the NTU set when ``../shared/data/ntu`` is there), fingerprints
every output, and saves the fingerprints or compares them with saved ones:

    python scripts/check_identical.py --save /tmp/before.json     # on the old code
    python scripts/check_identical.py --check /tmp/before.json    # on the new code

Fingerprints: for each ``.mcap``, the SHA-256 of every message (channel topic, schema name,
log and publish time, bytes) and of every metadata record except ``kinlog.provenance`` (the
parameters' spelling and the command line may change with the code); ``report.json`` and
``report.md`` and the figures byte for byte. ``.rrd`` files are left out: rerun-sdk writes
time-based row ids into them, so they differ between two runs of the same code. Files
present on one side only are listed (a refactor may add files, e.g. one fused file per
method) and count as a difference only with ``--strict``. ``--rename OLD=NEW`` (given the same
on both sides) maps a renamed name - a fusion method - wherever it is a whole value: the
``method`` of every fused message, string values and keys of the JSON metadata records and of
``report.json``; ``report.md`` is then still compared byte for byte.
Exit 0 when everything compared is identical, 1 otherwise.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
NTU = ROOT.parent / "shared" / "data" / "ntu"
SKIP_SUFFIXES = {".rrd", ".rbl", ".lock"}
SKIP_NAMES = {"run.json"}  # the runner's own log: timings and paths

# name -> (how the raw session is made, pipeline)
SESSIONS: dict[str, tuple[list[str] | None, str]] = {
    "demo": (None, "default"),
    "sim5_seed11_paper": (["--sensors", "5", "--seconds", "20", "--seed", "11"], "paper"),
    "arc3_seed5_default": (["--rig", "arc3", "--seconds", "20", "--seed", "5", "--gait", "variable"], "default"),
}


def _kinlog(*args: str) -> None:
    exe = Path(sys.executable).with_name("kinlog")
    env = dict(os.environ, RERUN_ANALYTICS="false")
    proc = subprocess.run([str(exe), *args], capture_output=True, text=True, env=env, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"kinlog {' '.join(args)} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")


def _renamed(value: object, renames: dict[str, str]) -> object:
    """A JSON value with every string equal to an old name replaced by the new one."""
    if isinstance(value, str):
        return renames.get(value, value)
    if isinstance(value, list):
        return [_renamed(v, renames) for v in value]
    if isinstance(value, dict):
        return {renames.get(k, k): _renamed(v, renames) for k, v in value.items()}
    return value


def _message_bytes(schema_name: str, data: bytes, renames: dict[str, str]) -> bytes:
    """A message's bytes; with renames, a FusedBody's method name is mapped (re-serialised)."""
    if not renames or schema_name != "kinlog.FusedBody":
        return data
    from kinlog.schemas import kinlog_pb2

    msg = kinlog_pb2.FusedBody.FromString(data)
    msg.method = renames.get(msg.method, msg.method)
    return msg.SerializeToString(deterministic=True)


def _mcap_fingerprint(path: Path, renames: dict[str, str]) -> dict[str, str]:
    from mcap.reader import make_reader

    out: dict[str, str] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        msgs = hashlib.sha256()
        count = 0
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            msgs.update(channel.topic.encode() + b"\0" + (schema.name if schema else "").encode() + b"\0")
            msgs.update(f"{message.log_time}:{message.publish_time}:".encode())
            data = _message_bytes(schema.name if schema else "", message.data, renames)
            msgs.update(hashlib.sha256(data).digest())
            count += 1
        out["messages"] = f"{count}:{msgs.hexdigest()}"
        for record in reader.iter_metadata():
            if record.name == "kinlog.provenance":
                continue
            meta = {k: json.dumps(_renamed(json.loads(v), renames), sort_keys=True) if renames and v[:1] in '[{"' else v
                    for k, v in record.metadata.items()}
            blob = json.dumps(meta, sort_keys=True).encode()
            out[f"metadata:{record.name}"] = hashlib.sha256(blob).hexdigest()
        for att in reader.iter_attachments():
            out[f"attachment:{att.name}"] = hashlib.sha256(att.data).hexdigest()
    return out


def fingerprint_folder(folder: Path, renames: dict[str, str]) -> dict[str, dict[str, str]]:
    """File name -> {part: digest} for every compared output in one session folder."""
    result: dict[str, dict[str, str]] = {}
    for path in sorted(folder.iterdir()):
        if not path.is_file() or path.suffix in SKIP_SUFFIXES or path.name in SKIP_NAMES or path.name.startswith("."):
            continue
        if path.suffix == ".mcap":
            result[path.name] = _mcap_fingerprint(path, renames)
        elif path.name == "report.json" and renames:
            value = _renamed(json.loads(path.read_text(encoding="utf-8")), renames)
            result[path.name] = {"text": json.dumps(value, sort_keys=True)}
        elif path.name in {"report.json", "report.md"}:
            result[path.name] = {"text": path.read_text(encoding="utf-8")}
        else:
            result[path.name] = {"bytes": hashlib.sha256(path.read_bytes()).hexdigest()}
    return result


def run_sessions(work: Path, with_ntu: bool, renames: dict[str, str]) -> dict[str, dict[str, dict[str, str]]]:
    prints: dict[str, dict[str, dict[str, str]]] = {}
    sessions = dict(SESSIONS)
    if with_ntu and NTU.is_dir():
        sessions["ntu"] = (["ntu"], "ntu")
    for name, (make, pipeline) in sessions.items():
        folder = work / name
        if make is None:
            _kinlog("demo", "--out", str(folder))
        else:
            folder.mkdir(parents=True)
            if make == ["ntu"]:
                files = sorted(str(f) for f in NTU.glob("*.skeleton"))
                _kinlog("import", "ntu", *files, "-o", str(folder / "raw.mcap"))
            else:
                _kinlog("simulate", "-o", str(folder / "raw.mcap"), *make)
            _kinlog("run", pipeline, str(folder))
        prints[name] = fingerprint_folder(folder, renames)
    return prints


def _digest_text(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def _leaves(value: object, prefix: str = "") -> dict[str, object]:
    """Dotted path -> leaf value of a JSON document."""
    if isinstance(value, dict):
        return {k: v for key, item in value.items() for k, v in _leaves(item, f"{prefix}{key}.").items()}
    if isinstance(value, list):
        return {k: v for i, item in enumerate(value) for k, v in _leaves(item, f"{prefix}{i}.").items()}
    return {prefix.rstrip("."): value}


def json_differences(old_text: str, new_text: str) -> str:
    """How two JSON documents differ: changed leaves, the largest numeric differences, where."""
    old, new = _leaves(json.loads(old_text)), _leaves(json.loads(new_text))
    changed = sorted(k for k in set(old) | set(new) if old.get(k, "<absent>") != new.get(k, "<absent>"))
    numeric = [(k, old[k], new[k]) for k in changed if isinstance(old.get(k), float) and isinstance(new.get(k), float)]
    worst_abs = max((abs(a - b) for _, a, b in numeric), default=0.0)
    worst_rel = max((abs(a - b) / max(abs(a), abs(b)) for _, a, b in numeric if a or b), default=0.0)
    where = sorted({".".join(k.split(".")[:2]) for k in changed})
    return (f"{len(changed)} of {len(old)} values changed ({len(changed) - len(numeric)} not numeric); "
            f"largest difference {worst_abs:.3g} absolute, {worst_rel:.3g} relative; in {', '.join(where)}")


def compare(before: dict, after: dict, strict: bool) -> int:
    problems = 0
    for session in sorted(set(before) | set(after)):
        old, new = before.get(session, {}), after.get(session, {})
        for fname in sorted(set(old) | set(new)):
            if fname not in old or fname not in new:
                side = "new only" if fname not in old else "old only"
                print(f"{session}/{fname}: {side}")
                problems += strict
                continue
            a, b = dict(old[fname]), dict(new[fname])
            detail = ""
            if "text" in a:
                if fname.endswith(".json") and a["text"] != b["text"]:
                    detail = ": " + json_differences(a["text"], b["text"])
                a, b = {"text": _digest_text(a["text"])}, {"text": _digest_text(b["text"])}
            diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
            if diff:
                problems += 1
                print(f"{session}/{fname}: DIFFERENT in {', '.join(diff)}{detail}")
    print("identical" if problems == 0 else f"{problems} difference(s)")
    return 0 if problems == 0 else 1


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--save", type=Path, help="write fingerprints here")
    mode.add_argument("--check", type=Path, help="compare with fingerprints saved here")
    parser.add_argument("--ntu", action="store_true", help="also run the NTU set (../shared/data/ntu)")
    parser.add_argument("--rename", action="append", default=[], metavar="OLD=NEW")
    parser.add_argument("--strict", action="store_true", help="files on one side only count as differences")
    args = parser.parse_args()
    renames = dict(r.split("=", 1) for r in args.rename)
    with tempfile.TemporaryDirectory(prefix="kinlog-identical-") as tmp:
        prints = run_sessions(Path(tmp), args.ntu, renames)
    if args.save:
        args.save.write_text(json.dumps(prints, indent=1, sort_keys=True), encoding="utf-8")
        print(f"saved fingerprints of {len(prints)} sessions to {args.save}")
        return 0
    before = json.loads(args.check.read_text(encoding="utf-8"))
    return compare(before, prints, args.strict)


if __name__ == "__main__":
    raise SystemExit(main())
