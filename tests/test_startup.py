"""What start-up imports, checked structurally (no timing): the CLI with every command
registered, a loaded pipeline and the runner's task table pull in none of the heavy modules;
those are imported where they are used (issue 18: ``kinlog --help`` and a no-op re-run start
at once)."""

from __future__ import annotations

import json
import pickle
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
HEAVY = ("scipy", "rerun", "sklearn", "matplotlib")
# kinlog's own heavy layers: the tasks, the viewer logs and the report
HEAVY_KINLOG = ("kinlog.tasks", "kinlog.viz", "kinlog.report")


def _loaded_after(code: str) -> list[str]:
    """Module names (of HEAVY and HEAVY_KINLOG) in sys.modules after running ``code`` in a fresh
    interpreter."""
    probe = (f"{code}\nimport json, sys\n"
             f"heavy = {HEAVY + HEAVY_KINLOG!r}\n"
             "print(json.dumps(sorted(m for m in sys.modules if any(m == h or m.startswith(h + '.') for h in heavy))))")
    res = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=REPO, check=True,
                         env={"RERUN_ANALYTICS": "false", "PATH": "/usr/bin:/bin"})
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_probe_sees_a_heavy_import() -> None:
    # the probe itself must be able to fail
    assert "scipy.spatial.transform" in _loaded_after("import scipy.spatial.transform")
    assert "kinlog.tasks.fuse" in _loaded_after("import kinlog.tasks.fuse")


def test_cli_with_all_commands_imports_nothing_heavy() -> None:
    code = "import kinlog.cli.main as m\nm._load()\nassert len(m.app.registered_commands) >= len(m.command_modules())"
    assert _loaded_after(code) == []


def test_loaded_pipeline_and_task_table_import_nothing_heavy() -> None:
    # what a no-op `kinlog run` needs: the pipeline, the runner and its task table
    toml = REPO / "pipelines" / "default.toml"
    load = f"load_pipeline({str(toml)!r})" if toml.is_file() else "default_pipeline()"
    code = ("from kinlog.pipeline.config import default_pipeline, load_pipeline\n"
            "from kinlog.pipeline.runner import default_tasks\nfrom kinlog.pipeline.steps import build_steps\n"
            f"s = build_steps({load})\nt = default_tasks()\nassert {{x.task for x in s}} | {{'preflight'}} == set(t)")
    assert _loaded_after(code) == []


def test_task_wrappers_pickle_and_call_the_task() -> None:
    from kinlog.pipeline.runner import default_tasks, fuse_task

    again = pickle.loads(pickle.dumps(default_tasks()))  # batch workers receive the table
    assert again["fuse"] is fuse_task
    # the wrapper imports the task where it is called: a wrong input is the task's own error
    import pytest

    from kinlog.errors import InputError

    with pytest.raises(InputError):
        again["fuse"](REPO / "no-such-aligned.mcap", REPO / "never-written.mcap")
