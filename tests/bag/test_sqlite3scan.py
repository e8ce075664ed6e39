"""Damaged ROS 2 sqlite3 bags: no metadata.yaml, a left-over write-ahead log, a copy cut short, a bad page."""

from __future__ import annotations

import logging
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from tests.bag.bagmaker import Spec, chunk_ns, write_bag
from tests.bag.test_extract import read_wav
from vbcli.bag.extract import ExtractOptions, extract_bag
from vbcli.bag.source import open_bag
from vbcli.cli import cli
from vbcli.errors import BagError
from vbcli.take import Gap
from vbcli.takecheck import validate_take

SPEC = Spec(fmt="ros2-sqlite3", chunks=200)


@pytest.fixture
def warnings(caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch) -> pytest.LogCaptureFixture:
    """The vbcli.bag warnings (a CLI run earlier in the process stops vbcli's propagation to the root logger)."""
    monkeypatch.setattr(logging.getLogger("vbcli"), "propagate", True)
    caplog.set_level(logging.WARNING, logger="vbcli.bag")
    return caplog


def make(tmp: Path, spec: Spec = SPEC) -> tuple[Path, np.ndarray]:
    bag = tmp / "rec"
    return bag, write_bag(bag, spec)


def rows(db: Path) -> list[tuple[int, str, int]]:
    """(id, topic, timestamp) of every message, read from an intact database."""
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as con:
        return con.execute("SELECT messages.id, topics.name, timestamp FROM messages JOIN topics "
                           "ON topics.id = topic_id ORDER BY messages.id").fetchall()


def leaf_pages(db: Path) -> list[tuple[int, list[int]]]:
    """(page number, row ids on it) of the messages table's leaf pages, parsed from the file."""
    data = db.read_bytes()
    size = int.from_bytes(data[16:18], "big")
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as con:
        pages = [r[0] for r in con.execute("SELECT pageno FROM dbstat WHERE name='messages' AND pagetype='leaf'")]
    out = []
    for no in pages:
        page = data[(no - 1) * size:no * size]
        ncells = int.from_bytes(page[3:5], "big")
        ids = []
        for k in range(ncells):
            pos = int.from_bytes(page[8 + 2 * k:10 + 2 * k], "big")
            _, pos = varint(page, pos)
            rowid, _ = varint(page, pos)
            ids.append(rowid)
        out.append((no, ids))
    return out


def varint(buf: bytes, pos: int) -> tuple[int, int]:
    value = 0
    for i in range(9):
        b = buf[pos + i]
        if i == 8:
            return (value << 8) | b, pos + 9
        value = (value << 7) | (b & 0x7F)
        if b < 0x80:
            return value, pos + i + 1
    raise AssertionError


def audio_chunk(spec: Spec, stamp_recv: int) -> int:
    """The chunk index of an audio message from its receive time (bagmaker: stamp + 2 ms)."""
    return next(i for i in range(spec.chunks) if chunk_ns(spec, i) + 2_000_000 == stamp_recv)


def test_killed_recorder_without_metadata_reads_everything(tmp_path: Path,
                                                           warnings: pytest.LogCaptureFixture) -> None:
    bag, sig = make(tmp_path)
    (bag / "metadata.yaml").unlink()
    res = extract_bag([bag], tmp_path / "t")
    assert res.stopped is None
    np.testing.assert_array_equal(read_wav(tmp_path / "t"), sig)
    assert "no metadata.yaml" in warnings.text and "all 201 messages were read, nothing lost" in warnings.text
    assert validate_take(tmp_path / "t") == []
    res = CliRunner().invoke(cli, ["extract", str(bag / "rec.db3"), "-o", str(tmp_path / "t2")])
    assert res.exit_code == 0, res.output
    assert "nothing lost" in res.output and "Traceback" not in res.output


def kill_mid_write(db: Path, keep: int) -> None:
    """What a recorder killed in WAL mode leaves: rows after id ``keep`` only in ``-wal`` (never checkpointed)."""
    code = f"""
import os, sqlite3
c = sqlite3.connect({str(db)!r}, isolation_level=None)
rows = c.execute("SELECT * FROM messages WHERE id > {keep}").fetchall()
c.execute("DELETE FROM messages WHERE id > {keep}")
c.execute("PRAGMA journal_mode=WAL")
c.execute("PRAGMA wal_autocheckpoint=0")
c.execute("BEGIN")
c.executemany("INSERT INTO messages VALUES (?, ?, ?, ?)", rows)
c.execute("COMMIT")
os._exit(0)
"""
    subprocess.run([sys.executable, "-c", code], check=True)


def test_write_ahead_log_is_read(tmp_path: Path) -> None:
    bag, sig = make(tmp_path)
    db = bag / "rec.db3"
    (bag / "metadata.yaml").unlink()
    kill_mid_write(db, keep=120)
    assert (bag / "rec.db3-wal").stat().st_size > 0
    with sqlite3.connect(f"file:{db}?immutable=1", uri=True) as con:  # how rosbags opens it: the log ignored
        assert con.execute("SELECT count(*) FROM messages").fetchone() == (120,)
    before = {p.name: p.read_bytes() for p in (db, bag / "rec.db3-wal")}
    res = extract_bag([bag], tmp_path / "t")
    assert res.stopped is None
    np.testing.assert_array_equal(read_wav(tmp_path / "t"), sig)  # the 81 messages in the log too
    assert {p.name: p.read_bytes() for p in (db, bag / "rec.db3-wal")} == before  # read-only


def test_cut_short_copy(tmp_path: Path) -> None:
    bag, sig = make(tmp_path)
    db = bag / "rec.db3"
    data = db.read_bytes()
    db.write_bytes(data[: int(len(data) * 0.6)])  # metadata.yaml stays: rosbags cannot open it, the scan can
    with pytest.raises(BagError, match=r"(?s)reading stopped at byte \d+: the file is cut short \(its header "
                       rf"says {len(data)} bytes\).*messages read.*--allow-truncated") as err:
        extract_bag([bag], tmp_path / "t")
    assert str(db) in str(err.value)
    assert validate_take(tmp_path / "t") == []
    res = extract_bag([bag], tmp_path / "t2", ExtractOptions(allow_truncated=True))
    out = read_wav(tmp_path / "t2")
    assert 0.5 * len(sig) < len(out) < 0.65 * len(sig)
    np.testing.assert_array_equal(out, sig[: len(out)])  # sample-exact up to the stop
    assert res.stopped is not None and res.stopped.offset_bytes == int(len(data) * 0.6)
    n_chunks = len(out) // SPEC.chunk
    assert res.stopped.last_ns is not None and res.stopped.last_ns >= chunk_ns(SPEC, n_chunks - 1) + 2_000_000
    assert "truncated" in res.manifest.source.notes


def test_cli_exit_status_for_a_cut_short_bag(tmp_path: Path) -> None:
    bag, _ = make(tmp_path)
    db = bag / "rec.db3"
    db.write_bytes(db.read_bytes()[:1_000_000])
    res = CliRunner().invoke(cli, ["extract", str(bag), "-o", str(tmp_path / "t")])
    assert res.exit_code == 1
    assert f"{db}: reading stopped at byte 1000000" in res.output and "--allow-truncated" in res.output
    res = CliRunner().invoke(cli, ["extract", str(bag), "-o", str(tmp_path / "t2"), "--allow-truncated"])
    assert res.exit_code == 0 and "reading stopped at byte 1000000" in res.output
    assert "Traceback" not in res.output


@pytest.mark.parametrize("metadata", [True, False])
def test_corrupt_page_in_the_middle(tmp_path: Path, metadata: bool) -> None:
    bag, sig = make(tmp_path)
    db = bag / "rec.db3"
    if not metadata:
        (bag / "metadata.yaml").unlink()
    by_id = {i: (topic, stamp) for i, topic, stamp in rows(db)}
    pages = leaf_pages(db)
    no, lost = pages[len(pages) // 2]
    assert lost == list(range(lost[0], lost[-1] + 1)) and all(by_id[i][0] == "/kinect/audio" for i in lost)
    data = bytearray(db.read_bytes())
    size = int.from_bytes(data[16:18], "big")
    data[(no - 1) * size:no * size] = np.random.default_rng(1).integers(0, 256, size, dtype=np.uint8).tobytes()
    db.write_bytes(bytes(data))

    with pytest.raises(BagError, match=rf"read to the end; skipped unreadable messages: ids {lost[0]}-{lost[-1]} "
                                       r"\(database disk image is malformed\)"):
        extract_bag([bag], tmp_path / "t")
    res = extract_bag([bag], tmp_path / "t2", ExtractOptions(allow_truncated=True))
    chunks = sorted(audio_chunk(SPEC, by_id[i][1]) for i in lost)
    expected = sig.copy()
    expected[chunks[0] * SPEC.chunk:(chunks[-1] + 1) * SPEC.chunk] = 0
    np.testing.assert_array_equal(read_wav(tmp_path / "t2"), expected)  # everything else sample-exact
    audio = res.manifest.streams.audio
    assert audio is not None
    assert audio.gaps == (Gap("gap", chunks[0] * SPEC.chunk, len(chunks) * SPEC.chunk,
                              chunk_ns(SPEC, chunks[-1] + 1)),)


def test_unreadable_database_is_a_clear_error(tmp_path: Path) -> None:
    bag, _ = make(tmp_path)
    db = bag / "rec.db3"
    (bag / "metadata.yaml").unlink()
    data = bytearray(db.read_bytes())
    data[:4096] = bytes(4096)  # the header page: nothing can be found any more
    db.write_bytes(bytes(data))
    res = CliRunner().invoke(cli, ["extract", str(bag), "-o", str(tmp_path / "t")])
    assert res.exit_code == 1
    assert f"{db}: the database cannot be read at all" in res.output
    assert ".recover" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "t").exists()


def test_listing_a_bag_without_metadata(tmp_path: Path) -> None:
    bag, _ = make(tmp_path, Spec(fmt="ros2-sqlite3", chunks=20, frames=5))
    (bag / "metadata.yaml").unlink()
    with open_bag([bag]) as src:
        assert src.recovered and src.stopped is None
        assert {t.topic: t.count for t in src.topics()} == {
            "/audio_info": 1, "/camera/rgb/camera_info": 1, "/camera/rgb/image_raw/compressed": 5,
            "/kinect/audio": 20}
        stamps = [t for _c, t, _r in src.messages(src.connections)]
        assert stamps == sorted(stamps) and len(stamps) == 27


def test_damaged_payload_found_while_reading(tmp_path: Path, warnings: pytest.LogCaptureFixture) -> None:
    """rosbags opens the bag (its checks do not read message data) and fails mid-way: the scan reads on."""
    spec = Spec(fmt="ros2-sqlite3", chunks=200, frames=60)
    bag, sig = make(tmp_path, spec)
    db = bag / "rec.db3"
    by_id = {i: (topic, stamp) for i, topic, stamp in rows(db)}
    leaves = dict(leaf_pages(db))
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as con:
        pageno = {path: no for path, no in con.execute("SELECT path, pageno FROM dbstat WHERE name='messages'")}

    def owner(path: str) -> int:  # '/02a/005+000000': an overflow page of cell 5 of leaf /02a/ -> its row id
        leaf, cell = path.split("/")[1], int(path.split("/")[2][:3], 16)
        return leaves[pageno[f"/{leaf}/"]][cell]

    # the first overflow page of an audio message that an image message precedes, past the middle
    path, no = next((path, no) for path, no in sorted(pageno.items(), key=lambda kv: kv[1])
                    if no > len(pageno) // 2 and path.endswith("+000000")
                    and by_id[owner(path)][0] == "/kinect/audio" and by_id[owner(path) - 1][0] != "/kinect/audio")
    lost = owner(path)
    data = bytearray(db.read_bytes())
    size = int.from_bytes(data[16:18], "big")
    data[(no - 1) * size:no * size] = np.random.default_rng(2).integers(0, 256, size, dtype=np.uint8).tobytes()
    db.write_bytes(bytes(data))
    res = extract_bag([bag], tmp_path / "t", ExtractOptions(allow_truncated=True))
    assert "reading on with the recovery scan" in warnings.text
    assert res.stopped is not None
    assert f"skipped unreadable messages: ids {lost} (database disk image is malformed); {len(by_id) - 1} messages " \
           "read" in res.stopped.describe()
    k = audio_chunk(spec, by_id[lost][1])
    expected = sig.copy()
    expected[k * spec.chunk:(k + 1) * spec.chunk] = 0
    np.testing.assert_array_equal(read_wav(tmp_path / "t"), expected)
    with open_bag([bag]) as src:  # not opened by rosbags after all: the bag was fine by its checks
        audio = [c for c in src.connections if c.topic == "/kinect/audio"]
        assert sum(1 for _ in src.messages(audio)) == spec.chunks - 1
        assert src.stopped is not None and f"ids {lost} (" in src.stopped.describe()  # the images are not lost


def test_rows_out_of_time_order_come_out_sorted(tmp_path: Path) -> None:
    """A recorder's threads can insert rows a little out of receive-time order; messages() sorts them."""
    from tests.bag.bagmaker import T0
    from vbcli.bag import types as T
    from vbcli.bag.writer import BagWriter

    rng = np.random.default_rng(3)
    stamps = [T0 + i * 10_000_000 + int(rng.integers(0, 35_000_000)) for i in range(300)]  # up to 3 rows late
    with BagWriter(tmp_path / "o", "ros2-sqlite3") as bag:
        for i, t in enumerate(stamps):
            bag.write("/a" if i % 2 else "/b", T.AUDIO_INFO, t, bag.msgs.audio_info(1, 16000 + i))
    (tmp_path / "o" / "metadata.yaml").unlink()
    with open_bag([tmp_path / "o"]) as src:
        got = [(t, src.deserialize(raw, T.AUDIO_INFO).sample_rate) for _c, t, raw in src.messages(src.connections)]
        assert src.stopped is None
    assert [t for t, _ in got] == sorted(stamps)
    assert [r for _, r in got] == [16000 + i for i in sorted(range(300), key=lambda i: (stamps[i], i))]
    with open_bag([tmp_path / "o"]) as src:
        window = [t for _c, t, _r in src.messages(src.connections, start=T0 + 1_000_000_000, stop=T0 + 2_000_000_000)]
    assert window == sorted(t for t in stamps if T0 + 1_000_000_000 <= t < T0 + 2_000_000_000)


def test_write_ahead_log_in_a_read_only_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Without -shm and a writable folder SQLite cannot open the log (SQLITE_CANTOPEN, seen as a non-root user
    on a 555 folder): the database is read alone and the stop says the log was left out."""
    bag, sig = make(tmp_path)
    (bag / "metadata.yaml").unlink()
    kill_mid_write(bag / "rec.db3", keep=120)
    (bag / "rec.db3-shm").unlink()
    connect = sqlite3.connect

    def refuse(database: str, **kw: object) -> sqlite3.Connection:
        if "mode=ro" in database:
            raise sqlite3.OperationalError("unable to open database file")
        return connect(database, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr("vbcli.bag.sqlite3scan.sqlite3.connect", refuse)
    with pytest.raises(BagError, match=r"read to the end; its write-ahead log rec.db3-wal cannot be read here .*"
                                       r"the messages in the log are left out; 120 messages read") as err:
        extract_bag([bag], tmp_path / "t")
    assert "--allow-truncated" in str(err.value)
    out = read_wav(tmp_path / "t")
    np.testing.assert_array_equal(out, sig[: len(out)])
    assert len(out) == 119 * SPEC.chunk  # the AudioInfo and 119 audio messages are in the database itself


def test_nothing_is_written_beside_a_database_in_wal_mode(tmp_path: Path) -> None:
    bag, sig = make(tmp_path)
    (bag / "metadata.yaml").unlink()
    kill_mid_write(bag / "rec.db3", keep=120)
    with sqlite3.connect(bag / "rec.db3") as con:  # checkpoints: the log is folded in and removed
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    con.close()
    (bag / "rec.db3-wal").unlink(missing_ok=True)
    (bag / "rec.db3-shm").unlink(missing_ok=True)
    extract_bag([bag], tmp_path / "t")
    np.testing.assert_array_equal(read_wav(tmp_path / "t"), sig)
    assert sorted(p.name for p in bag.iterdir()) == ["rec.db3"]


def test_split_bag_without_metadata_is_refused_clearly(tmp_path: Path) -> None:
    bag, _ = make(tmp_path, Spec(fmt="ros2-sqlite3", chunks=5))
    (bag / "metadata.yaml").unlink()
    (bag / "rec_1.db3").write_bytes((bag / "rec.db3").read_bytes())
    res = CliRunner().invoke(cli, ["extract", str(bag), "-o", str(tmp_path / "t")])
    assert res.exit_code == 1 and "Traceback" not in res.output
    assert f"{bag}: 2 .db3 files and no metadata.yaml" in res.output and "ros2 bag reindex" in res.output
