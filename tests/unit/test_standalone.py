"""The repository stands alone: nothing refers outside it; the recordings tests read are in it."""

from __future__ import annotations

import re
import subprocess

from common import messages
from common.keys import KEY_TABLE
from tests.support import DATA, REPO

#: what a clone must not depend on: the old sibling folder and the ways it was reached
OUTSIDE = re.compile(r"\.\./shared|parents\[3\]|[\"']shared[\"']\s*/\s*[\"']data[\"']")
SCANNED = ("tests", "services", "common", "Makefile", ".ci")
THIS = "tests/unit/test_standalone.py"  # it spells the patterns out

#: every recording the tests and benchmarks read, with its size in bytes
NEEDED = {
    "mitdb_100/100.hea": 166,
    "mitdb_100/100.dat": 1_950_000,
    "mitdb_100/100_annotations.csv": 59_738,
    "nk_bio_resting_5min_100hz.csv": 1_784_368,
    "nk_bio_eventrelated_100hz.csv": 874_067,
    "nk_ecg_1000hz.csv": 625_379,
    "gdd_exergame/features_all.csv": 137_431,
    "gdd_exergame/selected_3.csv": 5_875,  # the paper's selected features (test_feature_table,
    "gdd_exergame/selected_5.csv": 9_021,  # tests/bench/gdd_table.py)
    "gdd_exergame/selected_7.csv": 11_961,
    "sim_exergame/healthy_4levels.csv": 66_136,  # the real table's design, simulated
    "hr_power_ride/workout_1.csv": 44_284,  # the heart-rate model (test_hr_model, bench)
}


def _git(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, check=False)


def _files(*paths: str) -> list[str]:
    """Tracked files, and new ones a commit would take (untracked, not ignored)."""
    out = _git("ls-files", "--cached", "--others", "--exclude-standard", "-z", "--", *paths)
    assert out.returncode == 0, out.stderr
    return [f for f in out.stdout.split("\0") if f and (REPO / f).is_file()]


def test_no_file_refers_to_a_path_outside_the_repository() -> None:
    """No file under tests/, services/, common/, Makefile or .ci/ reads ../shared."""
    files = _files(*SCANNED)
    assert "tests/support.py" in files and "Makefile" in files
    hits = []
    for name in files:
        if name == THIS or (name.startswith("tests/data/") and not name.endswith(".md")):
            continue
        try:
            text = (REPO / name).read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue  # binary
        for n, line in enumerate(text.splitlines(), 1):
            if OUTSIDE.search(line):
                hits.append(f"{name}:{n}: {line.strip()}")
    assert not hits, "paths outside the repository:\n" + "\n".join(hits)


def test_every_recording_the_tests_need_is_in_tests_data() -> None:
    """Each recording is under tests/data/, complete, not git-ignored and in its README."""
    assert DATA == REPO / "tests" / "data"
    readme = (DATA / "README.md").read_text(encoding="utf-8")
    for name, size in NEEDED.items():
        path = DATA / name
        assert path.is_file(), f"{path} is missing"
        assert path.stat().st_size == size, f"{path}: {path.stat().st_size} bytes, not {size}"
        ignored = _git("check-ignore", "-q", str(path.relative_to(REPO)))
        assert ignored.returncode == 1, f"{path} is git-ignored: a clone would not have it"
        assert f"`{name}`" in readme, f"{name} is not described in the README"
    held = {f.removeprefix("tests/data/") for f in _files("tests/data")} - {"README.md"}
    assert held == set(NEEDED), f"tests/data holds files nothing reads: {held - set(NEEDED)}"


def test_ci_runs_make_test_in_a_fresh_clone() -> None:
    """.ci/run tests a clone placed where no sibling folder exists, and ends with make test."""
    run = (REPO / ".ci" / "run").read_text(encoding="utf-8")
    assert "set -euo pipefail" in run and "git clone" in run and "mktemp -d" in run
    assert run.rstrip().splitlines()[-1].strip().endswith("make test")


def test_architecture_key_table_is_the_key_table() -> None:
    """docs/architecture.md §3 lists exactly common/keys.py's keys, messages and deliveries."""
    text = (REPO / "docs" / "architecture.md").read_text(encoding="utf-8")
    section = text.split("## 3. Key space", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        if line.startswith("| `"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            key = cells[0].strip("`").replace("<", "{").replace(">", "}")
            rows[key] = (cells[1].split("`")[1] if "`" in cells[1] else None, cells[2])
    assert list(rows) == [r.pattern for r in KEY_TABLE]
    for r in KEY_TABLE:
        message, delivery = rows[r.pattern]
        assert delivery == r.delivery, r.pattern
        assert (getattr(messages, message) if message else None) == r.message, r.pattern
