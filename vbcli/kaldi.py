"""Kaldi data files and NIST STM: the one reader (and writer) of each format.

* ``text``, ``utt2spk`` (and any ``id rest-of-line`` file): ``read_kaldi_map``;
* ``segments``: ``utt rec start end`` in seconds, ``read_segments``;
* STM: ``file channel speaker begin end [<label>] words``, ``;;`` comments,
  ``read_stm``, which returns the Kaldi maps of the same segments.

Utterance ids made from an STM file (docs/format.md): ``<speaker>-<file>-<begin>``,
``begin`` in centiseconds on 7 digits (``ann-x-0000050`` for ``x 1 ann 0.50 ...``):
the speaker is a prefix of its utterances' ids, as Kaldi wants, and the ids sort
by time within a speaker and do not change when other segments are removed.
Segments of the pseudo-speaker ``inter_segment_gap`` and those whose words are
``ignore_time_segment_in_scoring`` are skipped.

Every reader names the file and line of a problem and raises the error class
its caller passes (``TakeError`` by default).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from vbcli.errors import TakeError, VbeamError
from vbcli.fsio import read_text, write_text

Segments = dict[str, tuple[str, float, float]]  # utt -> (recording, start s, end s)
IGNORED_WORDS = "ignore_time_segment_in_scoring"
GAP_SPEAKER = "inter_segment_gap"


def _lines(path: str | os.PathLike[str], what: str, error: type[VbeamError]) -> Iterable[tuple[int, str]]:
    """The numbered non-blank lines (a missing file: ``FileNotFoundError``)."""
    text = read_text(path, what, error)
    return ((n, line) for n, line in enumerate(text.splitlines(), 1) if line.strip())


def read_kaldi_map(path: str | os.PathLike[str], error: type[VbeamError] = TakeError) -> dict[str, str]:
    """``id rest-of-line`` lines (``text``, ``utt2spk``, ``wav.scp``) -> {id: rest}; an id twice is an error."""
    out: dict[str, str] = {}
    for lineno, line in _lines(path, "Kaldi 'id text' lines", error):
        key, _, rest = line.strip().partition(" ")
        if key in out:
            raise error(f"{path}: line {lineno}: id {key!r} appears twice")
        out[key] = rest.strip()
    return out


def _span(path: str | os.PathLike[str], lineno: int, start: str, end: str, line: str,
          error: type[VbeamError]) -> tuple[float, float]:
    try:
        a, b = float(start), float(end)
    except ValueError as exc:
        raise error(f"{path}: line {lineno}: start/end are not numbers: {line!r}") from exc
    if not 0 <= a < b < math.inf:
        raise error(f"{path}: line {lineno}: need 0 <= start < end (finite), found {a} {b}")
    return a, b


def read_segments(path: str | os.PathLike[str], error: type[VbeamError] = TakeError) -> Segments:
    """Kaldi ``segments``: ``utt rec start end`` (seconds) -> {utt: (rec, start, end)}, in file order."""
    out: Segments = {}
    for lineno, line in _lines(path, "Kaldi segments ('utt rec start end' lines)", error):
        parts = line.split()
        if len(parts) != 4:
            raise error(f"{path}: line {lineno}: expected 'utt rec start end', found {line!r}")
        start, end = _span(path, lineno, parts[2], parts[3], line, error)
        if parts[0] in out:
            raise error(f"{path}: line {lineno}: id {parts[0]!r} appears twice")
        out[parts[0]] = (parts[1], start, end)
    return out


@dataclass(frozen=True)
class KaldiData:
    """The Kaldi maps of one set of references (``segments`` and ``utt2spk`` may be empty)."""

    text: dict[str, str]
    segments: Segments
    utt2spk: dict[str, str]


def stm_utterance_id(speaker: str, recording: str, begin_s: float) -> str:
    """``<speaker>-<recording>-<begin in cs, 7 digits>``: the id of an STM segment."""
    return f"{speaker}-{recording}-{round(begin_s * 100):07d}"


def read_stm(path: str | os.PathLike[str], error: type[VbeamError] = TakeError) -> KaldiData:
    """NIST STM -> Kaldi maps, in file order, ids by ``stm_utterance_id`` (the module docstring)."""
    data = KaldiData({}, {}, {})
    try:
        lines = list(_lines(path, "an STM file ('file channel speaker begin end words' lines)", error))
    except FileNotFoundError as exc:
        raise error(f"{path}: STM file not found") from exc
    for lineno, line in lines:
        if line.startswith(";;"):
            continue
        parts = line.split()
        if len(parts) < 5:
            raise error(f"{path}: line {lineno}: expected 'file channel speaker begin end [<label>] words', "
                        f"found {line!r}")
        rec, _channel, speaker = parts[:3]
        begin, end = _span(path, lineno, parts[3], parts[4], line, error)
        words = parts[5:]
        if words and words[0].startswith("<") and words[0].endswith(">"):
            words = words[1:]
        if speaker.lower() == GAP_SPEAKER or (words and words[0].lower() == IGNORED_WORDS):
            continue
        utt = stm_utterance_id(speaker, rec, begin)
        if utt in data.text:
            raise error(f"{path}: line {lineno}: two segments of speaker {speaker} start at {begin} s")
        data.text[utt] = " ".join(words)
        data.segments[utt] = (rec, begin, end)
        data.utt2spk[utt] = speaker
    if not data.text:
        raise error(f"{path}: no segments in the STM file")
    return data


def write_kaldi_map(path: str | os.PathLike[str], items: Mapping[str, str], overwrite: bool = False) -> None:
    """``id value`` lines, in the order of ``items``."""
    write_text(Path(path), "".join(f"{k} {v}\n" for k, v in items.items()), overwrite=overwrite)


def write_segments(path: str | os.PathLike[str], segments: Mapping[str, tuple[str, float, float]],
                   overwrite: bool = False) -> None:
    """``utt rec start end`` lines, times in seconds with 4 decimals."""
    write_text(Path(path), "".join(f"{u} {rec} {a:.4f} {b:.4f}\n" for u, (rec, a, b) in segments.items()),
               overwrite=overwrite)
