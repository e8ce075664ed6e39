"""Fuzzing ``vbeam extract`` with damaged bags: ROS 1, MCAP and sqlite3, cut short or with bytes changed.

For every damaged copy of one small bag per format (audio, AudioInfo,
frames, camera info, joints, tf; several chunks) and one extract run on it:

* no traceback, exit 0, 1 or 2 (``tests.fuzz.takes.run``), for ``extract`` and ``extract --list``;
* the bag is not changed, no ``.partial`` is left, an output that was there
  is replaced only with ``--overwrite``;
* a take is there only after exit 0, or exit 1 saying the readable part was
  extracted; ``vbeam validate`` finds nothing wrong with it;
* its audio is what the oracle (``tests.fuzz.bagoracle``) allows: a bag cut
  short gives a sample-exact prefix of the undamaged bag's take, a bag with
  changed bytes the undamaged take minus the messages the damage hit
  (recorded as gaps or listed as skipped).

Examples per test: the hypothesis profile (tests/conftest.py: ``ci`` by
default, ``--hypothesis-profile thorough`` for local runs).  The minimal
cases of what the fuzzer found are kept as explicit tests
(tests/fuzz/test_bag_defects.py).
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.bag.bagmaker import Spec, write_bag
from tests.fuzz.bagoracle import Reference, check_flipped, check_prefix, read_take
from tests.fuzz.takes import partials, run, tree
from vbcli.bag.source import open_bag
from vbcli.takecheck import validate_take

FORMATS = ("ros1", "ros2-mcap", "ros2-sqlite3")
SPEC = dict(channels=2, chunks=24, chunk=160, frames=3, camera_infos=2, joints=8, tf=4, chunk_bytes=2048)
READABLE = "the readable part was extracted into"


@dataclass(frozen=True, repr=False)
class Base:
    root: Path  # the work directory: the bag as ``bag`` (file or folder)
    bag: str  # its name in root
    storage: str  # the file the damage goes into (relative to root)
    ref: Reference

    def __repr__(self) -> str:
        return f"Base({self.storage})"


def _bag_name(fmt: str) -> str:
    return "rec.bag" if fmt == "ros1" else "rec"


def build(root: Path, fmt: str) -> Base:
    """The bag, its undamaged take and where each of its messages lies in the storage file."""
    root.mkdir(parents=True)
    name = _bag_name(fmt)
    write_bag(root / name, Spec(fmt=fmt, **SPEC))  # type: ignore[arg-type]
    storage = name if fmt == "ros1" else next(p.name for p in (root / name).iterdir()
                                              if p.suffix in (".mcap", ".db3"))
    storage = storage if fmt == "ros1" else f"{name}/{storage}"
    data = (root / storage).read_bytes()
    spans = []
    seen: dict[str, int] = {}
    with open_bag([root / name]) as src:
        for conn, _t, raw in src.messages(src.connections):
            body = bytes(raw)
            at = data.find(body)
            index = seen.get(conn.topic, 0)
            seen[conn.topic] = index + 1
            if at >= 0:
                spans.append((at, at + len(body), conn.topic, index))
    res = run("extract", root / name, "-o", root / "reference", "-j", "1")
    assert res.exit_code == 0, res.output
    m, audio, joints = read_take(root / "reference")
    assert audio is not None and joints is not None
    ref = Reference(m, audio, SPEC["chunk"], joints, tuple(spans), "/kinect/audio")  # type: ignore[arg-type]
    shutil.rmtree(root / "reference")
    return Base(root, name, storage, ref)


class Bases:
    """The bases by format (a plain class: hypothesis prints failing cases with its repr)."""

    def __init__(self, items: dict[str, Base]) -> None:
        self.items = items

    def __getitem__(self, fmt: str) -> Base:
        return self.items[fmt]

    def __repr__(self) -> str:
        return "Bases(" + ", ".join(self.items) + ")"


@pytest.fixture(scope="module")
def bases(tmp_path_factory: pytest.TempPathFactory) -> Bases:
    top = tmp_path_factory.mktemp("fuzz-bags")
    return Bases({fmt: build(top / fmt, fmt) for fmt in FORMATS})


@dataclass(frozen=True)
class Damage:
    cut: int | None = None  # keep this many bytes
    flips: tuple[tuple[int, int], ...] = ()  # (offset, xor mask)
    no_metadata: bool = False  # the ROS 2 folder's metadata.yaml removed

    def apply(self, path: Path) -> None:
        data = bytearray(path.read_bytes())
        if self.cut is not None:
            del data[self.cut:]
        for at, mask in self.flips:
            data[at] ^= mask
        path.write_bytes(bytes(data))


def cuts(size: int) -> st.SearchStrategy[Damage]:
    return st.builds(Damage, cut=st.integers(0, size - 1), no_metadata=st.booleans())


def flips(size: int) -> st.SearchStrategy[Damage]:
    flip = st.tuples(st.integers(0, size - 1), st.integers(1, 255))
    return st.builds(Damage, flips=st.lists(flip, min_size=1, max_size=4).map(tuple), no_metadata=st.booleans())


def exercise(base: Base, damage: Damage, allow: bool, existing: bool, overwrite: bool, listing: bool = False) -> None:
    """Extract a damaged copy of ``base`` (with ``listing``, list it first: ``extract --list``, which
    may fail (exit 1) but writes nothing); check what the module docstring says."""
    with tempfile.TemporaryDirectory(prefix="fuzz-bag-") as tmp:
        root = Path(tmp) / "w"
        shutil.copytree(base.root, root)
        damage.apply(root / base.storage)
        if damage.no_metadata and (root / base.bag / "metadata.yaml").exists():
            (root / base.bag / "metadata.yaml").unlink()
        out = root / "take"
        if existing:
            out.mkdir()
            (out / "mine.txt").write_text("the user's own file\n")
        before = tree(root)
        if listing:
            shown = run("extract", "--list", "--json", root / base.bag)
            assert shown.exit_code in (0, 1) and tree(root) == before, shown.output
        argv = ["extract", root / base.bag, "-o", out, "-j", "1"] + (["--allow-truncated"] if allow else []) + (
            ["--overwrite"] if overwrite else [])
        res = run(*argv)
        after = tree(root)
        assert partials(root) == [], f"partial outputs left\n{res.output}"
        changed = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
        assert all(k == "take" or k.startswith("take/") for k in changed), f"changed {changed}\n{res.output}"
        if existing and not overwrite:  # refused ("output exists", or the bag's error found first), kept
            assert res.exit_code != 0 and changed == [], res.output
            return
        made = res.exit_code == 0 or (res.exit_code == 1 and READABLE in res.output)
        if not made:
            assert changed == [], f"exit {res.exit_code} changed {changed}\n{res.output}"
            return
        assert validate_take(out) == [], res.output
        if damage.cut is not None:
            check_prefix(base.ref, out)
        else:
            check_flipped(base.ref, out, base.ref.touched([at for at, _ in damage.flips]))


# an extract costs ~0.3 s (a sqlite3 bag with changed bytes more): half the profile's examples
# per test keeps the ci profile's whole fuzz suite under 2 minutes (ci: 20 per test, thorough: 500)
EXAMPLES = max(5, settings.default.max_examples // 2)


def fuzz(fmt: str, kind: str):  # type: ignore[no-untyped-def]
    @settings(max_examples=EXAMPLES)
    @given(data=st.data())
    def test(bases: Bases, data: st.DataObject) -> None:
        base = bases[fmt]
        size = (base.root / base.storage).stat().st_size
        damage = data.draw(cuts(size) if kind == "cut" else flips(size), label="damage")
        existing = data.draw(st.booleans(), label="existing")
        overwrite = data.draw(st.booleans(), label="overwrite") if existing else False
        listing = data.draw(st.sampled_from([False, False, False, True]), label="listing")
        exercise(base, damage, data.draw(st.booleans(), label="allow"), existing, overwrite, listing)

    return test


test_ros1_cut = fuzz("ros1", "cut")
test_ros1_flipped = fuzz("ros1", "flip")
test_mcap_cut = fuzz("ros2-mcap", "cut")
test_mcap_flipped = fuzz("ros2-mcap", "flip")
test_sqlite3_cut = fuzz("ros2-sqlite3", "cut")
test_sqlite3_flipped = fuzz("ros2-sqlite3", "flip")


@pytest.mark.parametrize("fmt", FORMATS)
def test_the_undamaged_bags_extract_whole(bases: Bases, fmt: str) -> None:
    """The properties mean something only if the base is sound: the bag extracts with exit 0, and
    the oracle accepts its own take, and its messages were found in the storage file."""
    base = bases[fmt]
    exercise(base, Damage(cut=None), allow=False, existing=False, overwrite=False)
    topics = {t for _lo, _hi, t, _i in base.ref.spans}
    assert {"/kinect/audio", "/joint_states", "/tf"} <= topics
    assert len(base.ref.audio) == SPEC["chunks"] * SPEC["chunk"]
