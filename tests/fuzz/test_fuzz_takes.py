"""Fuzzing every command that reads takes with damaged takes: CSV cells, JSON fields, WAV files, frames, refs, scores.

For every damaged copy of one small complete take (``tests.fuzz.takes.build_base``)
and one command run on it:

* no traceback, exit 0, 1 or 2 (``tests.fuzz.takes.run``);
* a failure's message names the damaged file, field or value (or says an
  output exists when it did and ``--overwrite`` was not given);
* a failure changes nothing: every file and directory there was is as it was,
  nothing was created, no ``.partial-*`` is left;
* a success changes only the command's outputs (and the take's take.json when
  the command adds to the take); an output that existed is replaced only with
  ``--overwrite``; what a command added to a take, ``vbeam validate`` finds
  nothing wrong with; no matplotlib figure is left open.

With ``consistent`` the damaged files' sizes and hashes are recorded in
take.json, so only their content can tell.  Examples per test: the hypothesis
profile (tests/conftest.py: ``ci`` by default, ``--hypothesis-profile
thorough`` for local runs).  The minimal cases of what the fuzzer found are
kept as explicit tests (tests/fuzz/test_take_defects.py).
"""

from __future__ import annotations

import fnmatch
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from tests.fuzz.takes import (
    CAMERA_FIELDS,
    COMMAND_DECODER,
    EVAL,
    FAST,
    HYP,
    MANIFEST_FIELDS,
    REPORT,
    SCORE_FIELDS,
    STM,
    TAKE,
    TRACKING,
    Damage,
    build_base,
    csv_damage,
    frame_damage,
    json_damage,
    lines_damage,
    open_figures,
    partials,
    rehash,
    run,
    tree,
    wav_damage,
)
from vbcli.takecheck import validate_take

T = TAKE
OUT = "out"


@dataclass(frozen=True)
class Command:
    """A command line (``{r}`` is the work directory) and what it may write: ``outputs`` (relative
    paths or patterns) and, with ``adds``, the take's take.json."""

    args: tuple[str, ...]
    outputs: tuple[str, ...] = ()
    adds: bool = False
    writes_existing: bool = False  # an output is there before every run (track's in-take aoi.csv)

    def argv(self, root: Path, overwrite: bool) -> list[str]:
        return [a.replace("{r}", str(root)) for a in self.args] + (["--overwrite"] if overwrite and self.outputs else [])

    def __repr__(self) -> str:
        return "vbeam " + " ".join(self.args)


def cmd(line: str, outputs: tuple[str, ...] = (), adds: bool = False, existing: bool = False) -> Command:
    return Command(tuple(line.split()), outputs, adds, existing)


READ_ONLY = [cmd(f"info {{r}}/{T}"), cmd(f"info --json {{r}}/{T}"), cmd(f"validate {{r}}/{T}"),
             cmd(f"validate --no-hash {{r}}/{T}")]
TRACK = [
    cmd(f"track {{r}}/{T} -o {{r}}/{OUT}/aoi.csv", (f"{OUT}/aoi.csv",)),
    cmd(f"track {{r}}/{T} -o - --eval", ()),
    cmd(f"track {{r}}/{T} --smooth", (f"{T}/aoi.csv",), adds=True, existing=True),
    cmd(f"track {{r}}/{T} -o {{r}}/{OUT}/aoi.csv --eval --json --plot {{r}}/{OUT}/aoi.png",
        (f"{OUT}/aoi.csv", f"{OUT}/aoi.png")),
]
METHODS = ("ref", "ds", "ds-aoi", "mvdr-aoi", "beamformit", "beamformit-aoi")
BEAMFORM = [
    *(cmd(f"beamform {{r}}/{T} -m {m} --name fz", (f"{T}/beams/fz.*",), adds=True) for m in METHODS),
    *(cmd(f"beamform {{r}}/{T} -m {m} -o {{r}}/{OUT}/b.wav", (f"{OUT}/b.wav", f"{OUT}/b.json", f"{OUT}/b.*"))
      for m in METHODS),
    cmd(f"beamform {{r}}/{T} -m ds-aoi --postfilter --lost blend -o {{r}}/{OUT}/b.wav", (f"{OUT}/b.wav", f"{OUT}/b.json")),
    cmd(f"beamform {{r}}/{T} -m ds-aoi --aoi {{r}}/{T}/aoi.csv --format float -o {{r}}/{OUT}/b.wav",
        (f"{OUT}/b.wav", f"{OUT}/b.json")),
]
EVALUATE = [
    cmd(f"beamform {{r}}/{T} --eval"),
    cmd(f"beamform {{r}}/{T} --eval --eval-ref reverberant --eval-ref direct"),
    cmd(f"beamform {{r}}/{T} -m ref --name fz --eval", (f"{T}/beams/fz.*",), adds=True),
    cmd(f"beamform {{r}}/{T} -m ds-aoi --name fz --eval --eval-ref early", (f"{T}/beams/fz.*",), adds=True),
    cmd(f"experiment eval {{r}}/{T} -o {{r}}/{OUT}/eval.csv", (f"{OUT}/eval.csv",)),
]
HYP_ARGS = f"--decoder hyp --hyp {{r}}/{HYP} {' '.join(FAST)}"
SCORE = [
    cmd(f"score {{r}}/{T} --beam ref --system fz {HYP_ARGS}", (f"{T}/scores/fz.json",), adds=True),
    cmd(f"score {{r}}/{T} --channel 2 --system fz {HYP_ARGS} --details --trn {{r}}/{OUT}/trn",
        (f"{T}/scores/fz.json", f"{OUT}/trn", f"{OUT}/trn/*.trn"), adds=True),
    cmd(f"score {{r}}/{T}/beams/ref.wav --refs {{r}}/{T}/refs {HYP_ARGS} -o {{r}}/{OUT}/s.json", (f"{OUT}/s.json",)),
    cmd(f"score --refs {{r}}/{T}/refs/text --segments {{r}}/{T}/refs/segments {HYP_ARGS} -o -"),
    cmd(f"score {{r}}/{T} {HYP_ARGS} --system fz", (f"{T}/scores/fz.json",), adds=True),
]
SCORE_COMMAND = [  # the command decoder decodes the audio (a subprocess per utterance)
    Command(("score", f"{{r}}/{T}/beams/ref.wav", "--refs", f"{{r}}/{STM}", "--decoder", "command", "--command",
             COMMAND_DECODER, "-j", "1", *FAST, "-o", f"{{r}}/{OUT}/s.json"), (f"{OUT}/s.json",)),
    Command(("score", f"{{r}}/{T}", "--channel", "1", "--system", "fz", "--decoder", "command",
             "--command", COMMAND_DECODER, "-j", "1", *FAST), (f"{T}/scores/fz.json",), adds=True),
]
COMPARE = [
    cmd(f"compare {{r}}/{T}/scores/ref.json {{r}}/{T}/scores/ch1.json {' '.join(FAST)}"),
    cmd(f"compare {{r}}/{T} {' '.join(FAST)} -o {{r}}/{OUT}/cmp.json", (f"{OUT}/cmp.json",)),
    cmd(f"report {{r}}/{T} --baseline ref {' '.join(FAST)}"),
    cmd(f"report {{r}}/{T} --baseline ch1 {' '.join(FAST)} -o {{r}}/{OUT}/rep", (f"{OUT}/rep", f"{OUT}/rep/*")),
    cmd(f"score --compare {{r}}/{T}/scores/ch1.json {{r}}/{T}/scores/ref.json {' '.join(FAST)}"),
]
EXPERIMENT = [
    cmd(f"experiment aoi {{r}}/{T}"),
    cmd(f"experiment aoi {{r}}/{T} -o {{r}}/{OUT}/t.csv", (f"{OUT}/t.csv",)),
    cmd(f"experiment plot-aoi {{r}}/{T} -o {{r}}/{OUT}/p.png", (f"{OUT}/p.png",)),
    cmd(f"experiment concat {{r}}/{TRACKING} {{r}}/{TRACKING} -o {{r}}/{OUT}/c.csv", (f"{OUT}/c.csv",)),
    cmd(f"experiment concat {{r}}/{T}/aoi.csv {{r}}/{T}/aoi.csv"),
    cmd(f"experiment table {{r}}/{EVAL}"),
    cmd(f"experiment summary {{r}}/{REPORT} --eval {{r}}/{EVAL} --tracking {{r}}/{TRACKING} --baseline beamformit "
        f"-o {{r}}/{OUT}/s.md", (f"{OUT}/s.md",)),
    cmd(f"experiment curves 5={{r}}/{REPORT} 10={{r}}/{REPORT} -o {{r}}/{OUT}/curves",
        (f"{OUT}/curves", f"{OUT}/curves/*")),
]

TABLE_FILES = [f"{T}/aoi.csv", f"{T}/frames.csv", f"{T}/joints.csv", f"{T}/base_pose.csv", f"{T}/truth/truth_aoi.csv"]
RESULT_FILES = [REPORT, TRACKING, EVAL]
WAV_FILES = [f"{T}/audio.wav", f"{T}/truth/clean.wav", f"{T}/truth/clean_early.wav", f"{T}/truth/clean_direct.wav",
             f"{T}/beams/ref.wav"]
REF_FILES = [f"{T}/refs/text", f"{T}/refs/segments", f"{T}/refs/utt2spk"]
MANIFEST = json_damage(f"{T}/take.json", MANIFEST_FIELDS)
SCORES = st.one_of(json_damage(f"{T}/scores/ref.json", SCORE_FIELDS), json_damage(f"{T}/scores/ch1.json", SCORE_FIELDS))


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = build_base(tmp_path_factory.mktemp("fuzz-takes") / "base")
    (root / OUT).mkdir()
    return root


def names_damage(output: str, damages: list[Damage]) -> bool:
    return any(name in output for d in damages for name in d.names)


def allowed(rel: str, command: Command) -> bool:
    return any(fnmatch.fnmatch(rel, pattern) for pattern in command.outputs) or (
        command.adds and rel in (f"{T}/take.json", f"{T}/.take.lock"))


def exercise(base: Path, damages: list[Damage], command: Command, overwrite: bool, existing: bool,
             consistent: bool) -> None:
    """Run ``command`` on a copy of ``base`` with ``damages`` made; check what the module docstring says."""
    with tempfile.TemporaryDirectory(prefix="fuzz-") as tmp:
        root = Path(tmp) / "w"
        shutil.copytree(base, root, symlinks=True)
        for d in damages:
            d.apply(root)
        if consistent:
            rehash(root / T)
        mine = [o for o in command.outputs if "*" not in o and Path(o).suffix and not (root / o).exists()] \
            if existing else []  # the user's own files where the command writes (output directories aside)
        for o in mine:
            (root / o).parent.mkdir(parents=True, exist_ok=True)
            (root / o).write_text("the user's own file\n")
        argv = command.argv(root, overwrite)
        before = tree(root)
        res = run(*argv)
        after = tree(root)
        assert partials(root) == [], f"{command}: partial outputs left\n{res.output}"
        assert open_figures() == [], f"{command}: left matplotlib figures open\n{res.output}"
        if res.exit_code:
            assert after == before, (f"{command} failed and changed {_changes(before, after)}\n{res.output}")
            exists = "output exists" in res.output and not overwrite
            assert exists or names_damage(res.output, damages), (
                f"{command}: the message names none of {[d.names for d in damages]}:\n{res.output}")
            return
        changed = _changes(before, after)
        stray = [k for k in changed if not allowed(k, command)]
        assert stray == [], f"{command} succeeded and changed {stray}, not its outputs\n{res.output}"
        if not overwrite:
            kept = [k for k in changed if k in before and before[k] != "dir" and k != f"{T}/take.json"]
            assert kept == [], f"{command} replaced {kept} without --overwrite\n{res.output}"
        if command.adds:  # what it added to the take is listed right in take.json (whatever else is wrong)
            own = [p for p in validate_take(root / T)
                   if any(fnmatch.fnmatch(str(Path(p.file).relative_to(root)), o) for o in command.outputs)]
            assert own == [], f"{command} added to the take what validate finds wrong: {own}"


def _changes(before: dict[str, str], after: dict[str, str]) -> list[str]:
    return sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))


def fuzz(commands: list[Command], damage: Callable[[Path], st.SearchStrategy[Damage]]) -> Callable[..., None]:
    """A test: a random command of ``commands`` on a copy of the base with one or two ``damage``."""

    @given(data=st.data())
    def test(base: Path, data: st.DataObject) -> None:
        damages = data.draw(st.lists(damage(base), min_size=1, max_size=2), label="damages")
        command = data.draw(st.sampled_from(commands), label="command")
        overwrite = data.draw(st.booleans(), label="overwrite")
        existing = command.writes_existing or data.draw(st.booleans(), label="existing")
        consistent = data.draw(st.booleans(), label="consistent")
        exercise(base, damages, command, overwrite, existing, consistent)

    return test


def _any(base: Path) -> st.SearchStrategy[Damage]:
    return st.one_of(
        MANIFEST, csv_damage(TABLE_FILES), wav_damage(WAV_FILES), frame_damage(base), lines_damage(REF_FILES),
        json_damage(f"{T}/camera.json", CAMERA_FIELDS), json_damage(f"{T}/truth/scene.json"),
        json_damage(f"{T}/beams/ref.json"), SCORES,
    )


test_info_and_validate = fuzz(READ_ONLY, _any)
test_track = fuzz(TRACK, lambda base: st.one_of(
    MANIFEST, frame_damage(base), csv_damage([f"{T}/frames.csv", f"{T}/truth/truth_aoi.csv", f"{T}/aoi.csv"]),
    json_damage(f"{T}/camera.json", CAMERA_FIELDS)))
test_beamform = fuzz(BEAMFORM, lambda base: st.one_of(
    MANIFEST, wav_damage([f"{T}/audio.wav"]), csv_damage([f"{T}/aoi.csv"])))
test_beamform_eval = fuzz(EVALUATE, lambda base: st.one_of(
    MANIFEST, wav_damage(WAV_FILES), lines_damage([f"{T}/refs/segments"]), json_damage(f"{T}/truth/scene.json")))
test_score = fuzz(SCORE, lambda base: st.one_of(
    MANIFEST, lines_damage([*REF_FILES, HYP]), wav_damage([f"{T}/beams/ref.wav", f"{T}/audio.wav"])))
test_score_decoding = fuzz(SCORE_COMMAND, lambda base: st.one_of(
    MANIFEST, lines_damage([STM, f"{T}/refs/text"]), wav_damage([f"{T}/beams/ref.wav", f"{T}/audio.wav"])))
test_compare_and_report = fuzz(COMPARE, lambda base: st.one_of(MANIFEST, SCORES))
test_experiment = fuzz(EXPERIMENT, lambda base: st.one_of(
    MANIFEST, csv_damage([f"{T}/aoi.csv", f"{T}/truth/truth_aoi.csv", *RESULT_FILES]),
    lines_damage([f"{T}/refs/segments", "results/report/report.md"]), json_damage(f"{T}/truth/scene.json")))


ALL = READ_ONLY + TRACK + BEAMFORM + EVALUATE + SCORE + SCORE_COMMAND + COMPARE + EXPERIMENT


@pytest.mark.parametrize("command", ALL, ids=repr)
def test_every_command_succeeds_on_the_undamaged_base(base: Path, command: Command) -> None:
    """The properties mean something only if the base is sound: every command succeeds on it
    (with --overwrite where an output is there already)."""
    with tempfile.TemporaryDirectory(prefix="fuzz-") as tmp:
        root = Path(tmp) / "w"
        shutil.copytree(base, root, symlinks=True)
        res = run(*command.argv(root, command.writes_existing))
        assert res.exit_code == 0, res.output
