"""Shared fixtures: the bundled example problem and the CLG benchmarks in ../shared."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CLG = ROOT.parent / "shared" / "benchmarks" / "clg"
FETCH = ROOT / "src" / "bklva" / "data" / "problems" / "fetch"


def clg_instances() -> list[Path]:
    if not CLG.is_dir():
        return []
    return sorted(p for p in CLG.glob("*/*") if (p / "d.pddl").exists())


def instance_id(p: Path) -> str:
    return p.name


needs_clg = pytest.mark.skipif(
    not CLG.is_dir(), reason=f"the CLG benchmarks are not at {CLG} (they ship beside the repository, not in it)"
)


def hidden_file(p: Path) -> Path | None:
    h = p / "hidden.pddl"
    return h if h.exists() else None


@pytest.fixture
def fetch_paths() -> tuple[Path, Path]:
    return FETCH / "domain.pddl", FETCH / "problem.pddl"


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


# Property-based fuzzing of bklva's readers (Hypothesis). The default profile ("ci") is seeded
# and small so the suite's time stays fixed; `pytest --hypothesis-profile=long` runs more.
# Hypothesis' own deadline is off: a wall-clock deadline per example flakes on a loaded machine.
# A hang is caught instead by tests/fuzz.py's `no_hang`, a limit far above any honest example.
from hypothesis import HealthCheck, settings  # noqa: E402

settings.register_profile(
    "ci",
    max_examples=200,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
settings.register_profile(
    "long",
    max_examples=5000,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
settings.load_profile("ci")
