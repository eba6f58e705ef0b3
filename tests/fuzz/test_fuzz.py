"""Fuzz every importer and every stage's MCAP reader (seeded): one clear error or a correct
result, never a traceback or a hang. ``make fuzz`` is the long run (``KINLOG_FUZZ_CASES``
cases per target, another block of mutations with ``KINLOG_FUZZ_SEED``)."""

from __future__ import annotations

import os
import zlib

import pytest

from tests.fuzz.harness import cases_from_env, run_cases
from tests.fuzz.targets import NTU, TARGETS

pytestmark = pytest.mark.slow  # whole sessions through several stages, or processes

CI_CASES = 30  # per target; the whole file runs in well under a minute


@pytest.fixture(scope="session")
def seeds_folder(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz-seeds")


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_fuzz_target(name, seeds_folder, tmp_path):
    target = TARGETS[name]
    if name == "ntu" and not NTU.exists():
        pytest.skip(f"{NTU} not present")
    seed = target.seed(seeds_folder)
    failures, n = run_cases(target, seed, tmp_path, cases_from_env(CI_CASES),
                            rng_seed=zlib.crc32(name.encode()) + int(os.environ.get("KINLOG_FUZZ_SEED", 0)))
    assert not failures, f"{len(failures)} of {n} cases failed:\n" + "\n".join(failures[:5])
