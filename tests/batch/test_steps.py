"""vbcli.batch.steps on one step of a real ``vbeam`` command: up to date by hash, and each file read
for its sha256 once a step run (vbcli.batch.steps.Digests)."""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from pathlib import Path

import pytest

from vbcli.batch import steps
from vbcli.batch.graph import Step


@pytest.fixture
def counted(monkeypatch: pytest.MonkeyPatch) -> Counter[str]:
    """How often each file was read for its sha256 (through the module's sha256_file)."""
    calls: Counter[str] = Counter()
    real = steps.sha256_file

    def sha256_file(path):
        calls[Path(path).name] += 1
        return real(path)

    monkeypatch.setattr(steps, "sha256_file", sha256_file)
    return calls


def _step_on_a_take(cwd: Path) -> Step:
    """A step that reads in.txt and the take's beam (which take.json also names) and writes out.txt."""
    (cwd / "in.txt").write_text("input\n")
    beam = cwd / "take" / "beams" / "a.wav"
    beam.parent.mkdir(parents=True)
    beam.write_bytes(b"beam bytes")
    ref = {"path": "beams/a.wav", "sha256": hashlib.sha256(b"beam bytes").hexdigest(), "bytes": 10}
    (cwd / "take" / "take.json").write_text(json.dumps({"streams": {"beams": {"a": ref}}}))
    return Step(key="beamform:a", kind="beamform", argv=("--version",), inputs=("in.txt", "take/beams/a.wav"),
                outputs=("out.txt",), stdout="out.txt", take="take", manifest=(("beams", "a"),))


def test_each_file_is_hashed_once_a_step_run_and_the_outcome_is_by_hash(tmp_path: Path, counted) -> None:
    step = _step_on_a_take(tmp_path)
    cwd, results = str(tmp_path), "results"

    first = steps.run_step(step, results, cwd)
    assert first.status == "ran" and (tmp_path / "out.txt").read_text().startswith("vbeam ")
    assert counted == {"in.txt": 1, "a.wav": 1, "out.txt": 1}
    stamp = json.loads(steps.stamp_path(tmp_path / results, step.key).read_text())
    assert stamp["inputs"]["take/beams/a.wav"] == hashlib.sha256(b"beam bytes").hexdigest()

    counted.clear()  # the stamp, the manifest and the inputs all name a.wav: read once
    assert steps.run_step(step, results, cwd).status == "up-to-date"
    assert counted == {"in.txt": 1, "a.wav": 1, "out.txt": 1}

    counted.clear()  # same size, other bytes: not up to date; the inputs recorded again without rereading
    (tmp_path / "in.txt").write_text("INPUT\n")
    assert steps.run_step(step, results, cwd).status == "ran"
    assert counted == {"in.txt": 1, "a.wav": 1, "out.txt": 2}  # out.txt: the stale stamp's, then the new one
    stamp = json.loads(steps.stamp_path(tmp_path / results, step.key).read_text())
    assert stamp["inputs"]["in.txt"] == hashlib.sha256(b"INPUT\n").hexdigest()

    (tmp_path / "take" / "beams" / "a.wav").write_bytes(b"BEAM BYTES")  # the manifest's sha256 no longer holds
    assert not steps.up_to_date(step, results, cwd)
    assert steps.manifest_problems(step, cwd) == [f"{tmp_path}/take/beams/a.wav: sha256 differs from take.json"]


def test_a_file_replaced_or_forgotten_is_read_again(tmp_path: Path, counted) -> None:
    (tmp_path / "f").write_text("one")
    digest = steps.Digests()
    first = steps.hashes(["f", "f"], str(tmp_path), digest)
    (tmp_path / "g").write_text("two")
    (tmp_path / "g").replace(tmp_path / "f")  # as vbcli.fsio writes: another file under the same name
    assert steps.hashes(["f"], str(tmp_path), digest) == {"f": hashlib.sha256(b"two").hexdigest()}
    assert first == {"f": hashlib.sha256(b"one").hexdigest()} and counted == {"f": 2}
    digest.forget()
    steps.hashes(["f"], str(tmp_path), digest)
    assert counted == {"f": 3}
