"""Reference transcripts: Kaldi ``text``/``segments``/``utt2spk`` or NIST STM.

An ``Utterance`` is one reference with its id, speaker, words and (when
known) its time span in seconds from audio sample 0.  ``build_references``
joins the Kaldi maps and checks that their ids agree; ``read_stm`` gives the
utterances of an STM file.  The files themselves are read by ``vbcli.kaldi``.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from vbcli.errors import ScoreError
from vbcli.fsio import read_text
from vbcli.kaldi import read_stm as read_stm_file

MAX_LISTED = 10


@dataclass(frozen=True)
class Utterance:
    id: str
    spk: str
    text: str
    start_s: float | None = None  # from audio sample 0
    end_s: float | None = None
    rec: str | None = None


def speaker_of(utt: str) -> str:
    """The speaker by the Kaldi convention: the part of the id before the first ``-``."""
    return utt.split("-", 1)[0]


def _listed(ids: list[str]) -> str:
    shown = ", ".join(ids[:MAX_LISTED])
    return shown + (f" ... ({len(ids)} in all)" if len(ids) > MAX_LISTED else "")


def build_references(
    text: Mapping[str, str],
    segments: Mapping[str, tuple[str, float, float]] | None = None,
    utt2spk: Mapping[str, str] | None = None,
    where: str = "references",
) -> list[Utterance]:
    """Join Kaldi maps into utterances (in segment start order when timed, else text order).

    Raises ``ScoreError`` listing the ids missing on each side when
    ``text`` and ``segments`` (or ``utt2spk``) do not cover the same ids,
    and when the segments belong to more than one recording.
    """
    if not text:
        raise ScoreError(f"{where}: no reference utterances (empty text file)")
    for other, name in ((segments, "segments"), (utt2spk, "utt2spk")):
        if other is None:
            continue
        no_other = sorted(set(text) - set(other))
        no_text = sorted(set(other) - set(text))
        if no_other or no_text:
            parts = []
            if no_other:
                parts.append(f"in text but not in {name}: {_listed(no_other)}")
            if no_text:
                parts.append(f"in {name} but not in text: {_listed(no_text)}")
            raise ScoreError(
                f"{where}: utterance ids of text and {name} do not match; " + "; ".join(parts),
                hint=f"text and {name} must list the same utterance ids",
            )
    if segments is not None:
        recs = sorted({rec for rec, _, _ in segments.values()})
        if len(recs) > 1:
            raise ScoreError(
                f"{where}: segments belong to {len(recs)} recordings ({_listed(recs)}); "
                "one audio file is scored at a time",
                hint="split the references per recording",
            )
    out = []
    for utt, words in text.items():
        spk = utt2spk[utt] if utt2spk is not None else speaker_of(utt)
        if segments is not None:
            rec, start, end = segments[utt]
            out.append(Utterance(utt, spk, words, float(start), float(end), rec))
        else:
            out.append(Utterance(utt, spk, words))
    if segments is not None:
        out.sort(key=lambda u: (u.start_s, u.id))
    return out


def read_stm(path: str | os.PathLike[str]) -> list[Utterance]:
    """The utterances of a NIST STM file (``vbcli.kaldi.read_stm``: ids ``<speaker>-<file>-<begin cs>``),
    in time order; the segments must belong to one recording."""
    data = read_stm_file(path, ScoreError)
    return build_references(data.text, data.segments, data.utt2spk, str(path))


_TRN_LINE = re.compile(r"^(.*?)\s*\(([^()\s]+)\)\s*$")


def read_hypotheses(path: str | os.PathLike[str]) -> dict[str, str]:
    """A hypothesis file: Kaldi ``utt words...`` lines, or trn ``words... (id)`` lines."""
    where = str(path)
    try:
        lines = read_text(path, "a hypothesis file (Kaldi 'utt words' or trn 'words (id)' lines)",
                          ScoreError).splitlines()
    except FileNotFoundError as exc:
        raise ScoreError(f"{where}: hypothesis file not found") from exc
    body = [(i, line) for i, line in enumerate(lines, 1) if line.strip()]
    if not body:
        raise ScoreError(f"{where}: the hypothesis file is empty",
                         hint="it holds a line per utterance: Kaldi 'utt words...' or trn 'words... (utt)' "
                         "(an utterance decoded as nothing: its id alone)")
    trn = bool(body) and all(_TRN_LINE.match(line) for _, line in body)
    out: dict[str, str] = {}
    for lineno, line in body:
        m = _TRN_LINE.match(line) if trn else None
        if m is not None:
            utt, words = m.group(2), m.group(1)
        else:
            utt, _, words = line.strip().partition(" ")
        if utt in out:
            raise ScoreError(f"{where}: line {lineno}: utterance {utt!r} appears twice")
        out[utt] = " ".join(words.split())
    return out


def match_hypotheses(
    refs: list[Utterance], hyps: Mapping[str, str], where: str = "hypotheses", left_out: Sequence[Utterance] = ()
) -> tuple[list[str], list[str]]:
    """Hypotheses in reference order (trn ids ``spk-utt`` accepted) and the ids that had none;
    hypotheses of the ``left_out`` utterances (references not scored, e.g. another speaker's) are
    dropped.

    Raises ``ScoreError`` listing hypothesis ids that match no reference.
    """
    by_key: dict[str, str] = {}
    for u in refs:
        by_key[u.id] = u.id
        by_key.setdefault(u.id if u.id.startswith(f"{u.spk}-") else f"{u.spk}-{u.id}", u.id)
    skipped = {key for u in left_out for key in (u.id, f"{u.spk}-{u.id}")} - set(by_key)
    hyps = {h: text for h, text in hyps.items() if h not in skipped}
    unknown = sorted(h for h in hyps if h not in by_key)
    if unknown:
        raise ScoreError(
            f"{where}: {len(unknown)} hypothesis id(s) match no reference utterance: {_listed(unknown)}",
            hint="are these the hypotheses of these references?",
        )
    found = {by_key[h]: text for h, text in hyps.items()}
    missing = [u.id for u in refs if u.id not in found]
    return [found.get(u.id, "") for u in refs], missing
