"""``largest_first``: parallel workers get the largest recordings first (longest processing time first)."""

from __future__ import annotations

from pathlib import Path

from kinlog.pipeline.batch import largest_first


def _session(root: Path, name: str, size: int | None) -> tuple[Path, str]:
    folder = root / name
    folder.mkdir()
    if size is not None:
        (folder / "raw.mcap").write_bytes(b"x" * size)
    return folder, name


def test_largest_recording_first_ties_keep_their_order(tmp_path: Path) -> None:
    jobs = [_session(tmp_path, n, size) for n, size in
            [("s1", 10), ("s2", 300), ("s3", 10), ("s4", 120), ("s5", None), ("s6", 300)]]
    assert [name for _, name in largest_first(jobs)] == ["s2", "s6", "s4", "s1", "s3", "s5"]

