"""The importer registry: ``kinlog import``'s subcommands are generated from it (the built-ins
and one registered from this file, with its options), its importers run the tasks, and bad
look-ups are refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from kinlog.cli import import_formats, importers
from kinlog.cli.import_formats import ImportFormat, ImportOption
from kinlog.errors import ParameterError
from kinlog.joints import KINECT_V2
from tests.conftest import command_app

BUILTIN = ("ntu", "azure-json", "csv", "trc", "c3d")


def _subcommands() -> dict:
    group = typer.main.get_command(command_app(importers))
    return group.commands["import"].commands  # type: ignore[attr-defined]


def test_subcommands_are_the_registered_importers():
    assert import_formats.names() == BUILTIN
    cmds = _subcommands()
    assert tuple(cmds) == BUILTIN
    opts = {n: {o for p in c.params for o in p.opts} for n, c in cmds.items()}
    assert {"-o", "--output", "--skip-bad-frames"} <= opts["ntu"] and "--sensor" not in opts["ntu"]
    assert {"--sensor", "--skip-bad-frames"} <= opts["azure-json"] and "--joint-set" in opts["csv"]
    assert "--marker-map" in opts["trc"] and "--marker-map" in opts["c3d"]


def test_a_registered_importer_becomes_a_subcommand(tmp_path: Path):
    calls = []

    def call(files, output, *, label="x", strict=False):
        calls.append((files, output, label, strict))
        return {"import": {"sensors": {"kinect1": {"frames": 2, "span_s": 0.5, "max_bodies": 1,
                                                   "joint_set": "kinect_v2"}}}}

    imp = ImportFormat("echo-test", "A test format.", call, "the files", many=True,
                       options=(ImportOption("label", "--label", str, "x", "a label"),
                                ImportOption("strict", "--strict", bool, False, "be strict")))
    import_formats.register(imp)
    try:
        assert import_formats.names() == (*BUILTIN, "echo-test")
        assert "echo-test" in _subcommands()
        out = tmp_path / "raw.mcap"
        res = CliRunner().invoke(command_app(importers),
                                 ["import", "echo-test", "a.txt", "b.txt", "-o", str(out), "--label", "y", "--strict"])
        assert res.exit_code == 0, (res.output, res.exception)
        assert calls == [([Path("a.txt"), Path("b.txt")], out, "y", True)]
        assert "kinect1: 2 frames" in res.output
    finally:
        import_formats.unregister("echo-test")
    assert "echo-test" not in _subcommands()


def test_csv_importer_through_the_registry_and_the_cli(tmp_path: Path):
    from kinlog.io import read_raw

    rows = ["time_ns,sensor,body,joint,x,y,z,state"]
    for f in range(3):
        for j, name in enumerate(KINECT_V2.joints):
            rows.append(f"{1000 + f * 33_333_333},kinect2,1,{name},{0.01 * j},{1.0 + 0.1 * f},2.5,2")
    src = tmp_path / "s.csv"
    src.write_text("\n".join(rows) + "\n")
    import_formats.get("csv").run([src], tmp_path / "a.mcap")
    res = CliRunner().invoke(command_app(importers), ["import", "csv", str(src), "-o", str(tmp_path / "b.mcap")])
    assert res.exit_code == 0, (res.output, res.exception)
    for name in ("a.mcap", "b.mcap"):
        raw = read_raw(tmp_path / name)["kinect2"]
        p = raw.positions[:, 0]  # the one body
        np.testing.assert_allclose(p[:, :, 0], np.tile(0.01 * np.arange(25), (3, 1)), atol=1e-6)
        np.testing.assert_allclose(p[:, 0, 1], [1.0, 1.1, 1.2], atol=1e-6)


def test_bad_lookups_and_registrations(tmp_path: Path):
    with pytest.raises(ParameterError, match="registered: ntu, azure-json, csv, trc, c3d"):
        import_formats.get("openpose")
    with pytest.raises(ParameterError, match="already registered"):
        import_formats.register(import_formats.get("csv"))
    with pytest.raises(ParameterError, match="Importer protocol"):
        import_formats.register(object())  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="one file expected, got 2"):
        import_formats.get("csv").run([tmp_path / "a", tmp_path / "b"], tmp_path / "o.mcap")
    assert not (tmp_path / "o.mcap").exists()
