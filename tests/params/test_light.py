"""kinlog.params stays light: the parameter classes load without numpy or any stage, so a
pipeline file is read (and ``kinlog --help`` lists the presets) without importing them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _modules_after(code: str) -> list[str]:
    probe = f"{code}\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"
    res = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=REPO, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_parameter_classes_import_neither_numpy_nor_a_stage() -> None:
    loaded = _modules_after("import kinlog.params.clean, kinlog.params.align, kinlog.params.fuse\n"
                            "from kinlog.params.clean import CleanParams\nCleanParams.paper()")
    assert "kinlog.params.fuse" in loaded  # the probe saw the import
    heavy = [m for m in loaded if m == "numpy" or m.startswith(("numpy.", "kinlog.stages"))]
    assert heavy == []


def test_a_box_by_joint_name_imports_the_joint_sets_only_when_checked() -> None:
    loaded = _modules_after("from kinlog.params.clean import RegionParams\n"
                            "RegionParams(boxes={'knee_left': (0, 1, 0, 1, 0, 1)})")
    assert "kinlog.joints" in loaded and not any(m.startswith("kinlog.stages") for m in loaded)
