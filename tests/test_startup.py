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


# what a no-op re-run must not import either (issue 18: <= 0.5 s): the array and codec stack, and
# the pydantic that typer's value conversion imports (kinlog.cli._coercion)
NOOP_FORBIDDEN = ("numpy", "google.protobuf", "kinlog.schemas", "kinlog.io.codec", "kinlog.io.reader", "mcap.reader",
                  "pydantic", "multiprocessing", *HEAVY, *HEAVY_KINLOG)


def _cli_modules(args: list[str]) -> tuple[int, str, list[str]]:
    """(exit status, stdout, the NOOP_FORBIDDEN modules loaded) of ``kinlog ARGS`` in a fresh interpreter."""
    probe = ("import atexit, json, sys\n"
             f"bad = {NOOP_FORBIDDEN!r}\n"
             "atexit.register(lambda: print('MODULES ' + json.dumps(sorted(m for m in sys.modules "
             "if any(m == h or m.startswith(h + '.') for h in bad)))))\n"
             f"sys.argv = ['kinlog', *{args!r}]\n"
             "from kinlog.cli.main import main\nmain()\n")
    res = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=REPO,
                         env={"RERUN_ANALYTICS": "false", "PATH": "/usr/bin:/bin", "COLUMNS": "200"})
    line = next(ln for ln in res.stdout.splitlines() if ln.startswith("MODULES "))
    return res.returncode, res.stdout, json.loads(line.split(" ", 1)[1])


def test_probe_sees_numpy_in_a_command_that_reads_data(tmp_path) -> None:
    # the probe can fail: a command that reads a recording's data imports numpy and the codec
    import pytest

    sample = next(iter(sorted((REPO / "recordings").rglob("*.mcap"))), None)
    if sample is None:
        pytest.skip("no sample recording shipped")
    code, out, mods = _cli_modules(["info", str(sample)])
    assert code == 0 and "numpy" in mods and "kinlog.io.reader" in mods, out


def test_a_no_op_rerun_imports_no_numpy_protobuf_or_pydantic(tmp_path) -> None:
    import pytest

    from tests.pipeline.sessions import simulated_session

    pytest.importorskip("kinlog.tasks.clean")
    s = simulated_session(tmp_path / "S", seed=3, seconds=6.0)
    first, out, _ = _cli_modules(["run", "paper", str(s), "--no-rrd"])
    assert first == 0 and " 0 ran" not in out, out
    code, out, mods = _cli_modules(["run", "paper", str(s), "--no-rrd"])
    assert code == 0 and "0 ran" in out, out
    assert mods == [], mods
