"""What the take of a damaged bag may be, given the take of the undamaged bag (the reference).

A bag cut short gives a *prefix*: the reference's audio up to some sample,
exactly (``check_prefix``), gaps inside it only where the damaged take records
them and says why (messages skipped, rows lost, reading stopped).

A bag with bytes changed gives the reference *minus what the damage hit*
(``check_flipped``): every audio message of the reference whose bytes were not
changed (``untouched``) is in the damaged take with its samples exactly, in
order, or is missing where the damaged take records a gap, has ended, or lists
lost messages; every other sample is a zero of a recorded gap or belongs to a
message whose bytes were changed (whose content nothing can check: a flipped
sample in a PCM payload is still a sample).  Joint rows: each row is the
reference's row of that stamp, or comes from a changed message.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vbcli.take import TABLES, Manifest, Take, read_table

KEY = 4  # frames of a chunk that identify it (random 16-bit audio: unique)


@dataclass(frozen=True, repr=False)
class Reference:
    """The undamaged bag's take: its audio ``(samples, channels)``, chunk size, joints, and where each
    message lies in the storage file (``spans``: (first byte, end byte, topic, index in its topic))."""

    manifest: Manifest
    audio: np.ndarray
    chunk: int
    joints: dict[str, np.ndarray]
    spans: tuple[tuple[int, int, str, int], ...]
    audio_topic: str

    def touched(self, offsets: list[int], margin: int = 48) -> set[tuple[str, int]]:
        """The messages a changed byte at one of ``offsets`` lies in (its data, or ``margin`` bytes
        before it: the record header with its stamps)."""
        out = set()
        for at in offsets:
            for lo, hi, topic, index in self.spans:
                if lo - margin <= at < hi:
                    out.add((topic, index))
        return out


def read_take(path: Path) -> tuple[Manifest, np.ndarray | None, dict[str, np.ndarray] | None]:
    take = Take.open(path)
    m = take.manifest
    audio = None
    if m.streams.audio is not None:
        import soundfile as sf

        audio, _ = sf.read(path / m.streams.audio.file.path, dtype="int16", always_2d=True)
    joints = read_table(path / m.streams.joints.file.path, TABLES["joints"]) if m.streams.joints else None
    return m, audio, joints


def damage_reported(m: Manifest) -> bool:
    """The take says that something of the bag was not read."""
    return bool(m.source.skipped) or "truncated" in m.source.notes or "skipped unreadable" in m.source.notes


def _gap_mask(m: Manifest, n: int, chunk: int, overlap_slack: bool) -> np.ndarray:
    """Samples inside the take's recorded gaps (zeros), and around its overlaps (trimmed samples)."""
    mask = np.zeros(n, bool)
    assert m.streams.audio is not None
    for g in m.streams.audio.gaps:
        lo, hi = g.start_sample, g.start_sample + g.length_samples
        if g.kind == "overlap" or overlap_slack:
            lo, hi = lo - chunk, hi + chunk
        mask[max(0, lo):max(0, min(n, hi))] = True
    return mask


def _same_format(ref: Reference, m: Manifest, audio: np.ndarray) -> None:
    a, r = m.streams.audio, ref.manifest.streams.audio
    assert a is not None and r is not None
    assert (a.sample_rate_hz, a.channels, a.sample_format) == (r.sample_rate_hz, r.channels, r.sample_format), (
        f"audio format {a.sample_rate_hz} Hz {a.channels} ch {a.sample_format} is not the reference's")
    assert audio.shape[1] == ref.audio.shape[1] and len(audio) == a.samples


def check_prefix(ref: Reference, path: Path) -> None:
    """The take of the bag cut short: the reference's audio from its start (or from a later chunk
    when the first were lost), sample-exact, up to where it ends; zeros only in recorded gaps."""
    m, audio, joints = read_take(path)
    if audio is None:
        return
    _same_format(ref, m, audio)
    a, r = m.streams.audio, ref.manifest.streams.audio
    assert a is not None and r is not None
    shift = (a.start_ns - r.start_ns) * a.sample_rate_hz / 1e9
    assert abs(shift - round(shift)) < 1e-6 and shift >= 0, f"audio starts {shift} samples into the reference"
    shift = round(shift)
    want = ref.audio[shift:shift + len(audio)]
    assert len(want) == len(audio), f"{len(audio)} samples from {shift}: longer than the reference ({len(ref.audio)})"
    bad = np.flatnonzero((audio != want).any(axis=1))
    if len(bad):
        gaps = _gap_mask(m, len(audio), ref.chunk, overlap_slack=False)
        unexplained = bad[~gaps[bad]]
        assert not len(unexplained), (f"samples {unexplained[:5]} differ from the reference's (shifted {shift}) "
                                      f"outside any recorded gap; gaps {m.streams.audio.gaps}")  # type: ignore[union-attr]
        assert not audio[bad].any(), "a recorded gap holds other samples than zeros"
        assert damage_reported(m), f"audio lost inside the take, not reported: {m.source.notes}"
    _check_joints(ref, joints, set())


def check_flipped(ref: Reference, path: Path, touched: set[tuple[str, int]]) -> None:
    """The take of the bag with changed bytes: see the module docstring."""
    m, audio, joints = read_take(path)
    _check_joints(ref, joints, touched)
    if audio is None or any(t == "/audio_info" for t, _ in touched):
        return  # (a changed AudioInfo may say another rate or format: nothing to compare the samples with)
    _same_format(ref, m, audio)
    n, chunk = len(audio), ref.chunk
    index: dict[bytes, list[int]] = {}
    for k in range(0, max(0, n - KEY + 1)):
        index.setdefault(audio[k:k + KEY].tobytes(), []).append(k)
    covered = np.zeros(n, bool)
    last = -1
    chunks = len(ref.audio) // chunk
    touched_audio = {i for t, i in touched if t == ref.audio_topic}
    missing = []
    for j in range(chunks):
        block = ref.audio[j * chunk:(j + 1) * chunk]
        at = _find(block, audio, index)
        if at is None:
            if j not in touched_audio:
                missing.append(j)
            continue
        start, lo, hi = at  # block[lo:hi] == audio[start:start + hi - lo]
        if j not in touched_audio:
            assert start >= last, f"reference chunk {j} is at sample {start}, before the previous chunk's end {last}"
        covered[start:start + hi - lo] = True
        last = start + hi - lo
    gaps = _gap_mask(m, n, chunk, overlap_slack=True)
    stray = np.flatnonzero(~covered & ~gaps & audio.any(axis=1))
    if stray.size and not touched_audio:
        raise AssertionError(f"samples {stray[:5]} are neither the reference's audio nor zeros of a recorded gap")
    zeros = np.flatnonzero(~covered & ~gaps & ~audio.any(axis=1))
    if zeros.size and not touched_audio:
        raise AssertionError(f"zeros at samples {zeros[:5]} that no recorded gap explains")
    if missing:
        end = last if last >= 0 else 0
        inner = [j for j in missing if j * chunk < end - chunk]  # lost before the end of the take
        assert not inner or damage_reported(m) or m.streams.audio.gaps or touched_audio, (  # type: ignore[union-attr]
            f"reference chunks {inner} are missing from the take without a word")


def _find(block: np.ndarray, audio: np.ndarray, index: dict[bytes, list[int]]) -> tuple[int, int, int] | None:
    """Where ``block`` (or its tail after a trimmed head) lies in ``audio``: (start, lo, hi) with
    ``block[lo:hi]`` found whole at ``start``; None when it is not there."""
    for lo in range(0, len(block) - KEY + 1, KEY):
        for start in index.get(block[lo:lo + KEY].tobytes(), ()):
            hi = min(len(block), lo + len(audio) - start)
            if np.array_equal(audio[start:start + hi - lo], block[lo:hi]):
                return start, lo, hi
        if lo >= 4 * KEY:  # a few tries from the head: an overlap trims a chunk's head only
            break
    return None


def _check_joints(ref: Reference, joints: dict[str, np.ndarray] | None, touched: set[tuple[str, int]]) -> None:
    """Each joints row is the reference's row of its stamp, or from a message whose bytes changed."""
    if joints is None:
        return
    rows = {int(s): i for i, s in enumerate(ref.joints["stamp_ns"])}
    hit = {i for t, i in touched if t == "/joint_states"}
    cols = [c for c in joints if c != "stamp_ns" and c in ref.joints]
    for k, stamp in enumerate(joints["stamp_ns"]):
        i = rows.get(int(stamp))
        if i is None or i in hit:
            assert hit, f"joints row at {stamp} ns is not one of the reference's"
            continue
        for c in cols:
            a, b = joints[c][k], ref.joints[c][i]
            assert (np.isnan(a) and np.isnan(b)) or a == b, f"joints {c} at {stamp} ns: {a}, not {b}"
