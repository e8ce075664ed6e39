"""Speech material: the sentence pool read by flite, or a user corpus (Kaldi or LibriSpeech folders).

The pool (``vbcli/data/sentences.tsv``) is split once and for all: the
``test`` split (the 300 sentences every reproduction run is drawn from) and
the ``train`` split (adaptation data and the task language model only, no
sentence equal to a test sentence).  Every draw names its split, so that a
test condition can never read a training sentence, nor the other way round.

All audio is returned mono float64 at 16 kHz, peak-safe, unit active RMS
(``normalise``); the simulator sets the level at the reference microphone.
"""

from __future__ import annotations

import csv
import functools
import hashlib
import os
import re
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from importlib import resources
from pathlib import Path

import numpy as np

# soundfile and scipy are imported where they are used: `vbeam simulate --help` imports this module
# (for SPLITS) and must not load them.
from vbcli.errors import MissingToolError, SimulationError, UsageError

FS = 16000
FLITE_VOICES = ("slt", "rms", "awb", "kal16")
SENTENCES_FILE = "data/sentences.tsv"  # in the vbcli package
SPLITS = ("test", "train")
STYLES = ("news", "command")
_COLUMNS = ["id", "split", "style", "source", "text"]


@dataclass(frozen=True)
class Utterance:
    speaker: str  # no "-" (sclite takes the speaker as the part before the first "-")
    text: str  # reference words, upper case, no punctuation
    audio: np.ndarray  # mono float64 at 16 kHz
    sentence: str | None = None  # the pool sentence's id (``test-0012``), or the corpus's utterance id


@dataclass(frozen=True)
class Sentence:
    id: str  # ``test-0001``, ``train-0001``...
    split: str  # one of SPLITS
    style: str  # one of STYLES
    source: str  # v1 (vbeam 0.1's pool), written (by hand) or grammar (vbcli/data/make_commands.py)
    text: str  # as flite reads it, with punctuation


def sentences_text() -> str:
    """The pool file as it is packaged."""
    return resources.files("vbcli").joinpath(SENTENCES_FILE).read_text(encoding="utf-8")


def sentences_sha256() -> str:
    return hashlib.sha256(sentences_text().encode("utf-8")).hexdigest()


def check_split(split: str) -> str:
    if split not in SPLITS:
        raise UsageError(f"unknown sentence split {split!r}", hint=f"use one of {', '.join(SPLITS)}")
    return split


@functools.lru_cache(maxsize=1)
def _all_sentences() -> tuple[Sentence, ...]:
    where = f"vbcli/{SENTENCES_FILE}"
    lines = [line for line in sentences_text().splitlines() if line.strip() and not line.startswith("#")]
    rows = list(csv.reader(lines, delimiter="\t", quoting=csv.QUOTE_NONE))
    if not rows or rows[0] != _COLUMNS:
        raise SimulationError(f"{where}: the header must be {' '.join(_COLUMNS)}",
                              hint="the packaged sentence pool is damaged: reinstall vbeam")
    out: list[Sentence] = []
    ids: set[str] = set()
    for k, row in enumerate(rows[1:], 2):
        if len(row) != len(_COLUMNS) or row[1] not in SPLITS or row[2] not in STYLES or row[0] in ids \
                or not row[4].strip():
            raise SimulationError(f"{where}: row {k} {row!r} is not id, split ({'/'.join(SPLITS)}), "
                                  f"style ({'/'.join(STYLES)}), source, text with a new id",
                                  hint="the packaged sentence pool is damaged: reinstall vbeam")
        ids.add(row[0])
        out.append(Sentence(*row))
    return tuple(out)


def sentences(split: str | None = None) -> list[Sentence]:
    """The pool's sentences in file order: one split, or all of them (``None``)."""
    if split is not None:
        check_split(split)
    return [s for s in _all_sentences() if split is None or s.split == split]


def sentence_pool(split: str = "test") -> list[str]:
    """The texts of one split (test: the 300 news-style sentences and robot commands of vbeam 0.1)."""
    return [s.text for s in sentences(split)]


def draw_sentences(n: int, rng: np.random.Generator, split: str = "test") -> list[Sentence]:
    """``n`` sentences of ``split`` without repetition (cycling through new permutations when n > split)."""
    pool = sentences(split)
    order: list[int] = []
    while len(order) < n:
        order += list(rng.permutation(len(pool)))
    return [pool[i] for i in order[:n]]


def reference_words(sentence: str) -> str:
    """``"Go to the kitchen."`` -> ``"GO TO THE KITCHEN"``."""
    words = re.sub(r"[^A-Za-z0-9' ]+", " ", sentence).upper().split()
    return " ".join(words)


def flite_path() -> str:
    path = shutil.which("flite")
    if path is None:
        raise MissingToolError(
            "flite is not installed (the simulator reads its sentences with it)",
            hint="install it with `apt-get install flite`, or give your own recordings with --speech DIR",
        )
    return path


def to_16k(audio: np.ndarray, rate: int) -> np.ndarray:
    if rate == FS:
        return audio
    frac = Fraction(FS, int(rate)).limit_denominator(1000)
    from scipy.signal import (
        resample_poly,  # imported here: `vbeam simulate --help` needs SPLITS, not scipy
    )

    return resample_poly(audio, frac.numerator, frac.denominator)


def normalise(audio: np.ndarray, floor_db: float = -40.0) -> np.ndarray:
    """Scale to unit RMS over the active part (frames within ``floor_db`` of the loudest)."""
    x = np.asarray(audio, float)
    frame = 320
    n = len(x) // frame
    if n == 0:
        return x
    e = np.mean(x[: n * frame].reshape(n, frame) ** 2, axis=1)
    active = e > e.max() * 10 ** (floor_db / 10)
    rms = float(np.sqrt(np.mean(e[active]))) if np.any(active) else 1.0
    return x / rms if rms > 0 else x


def flite_say(text: str, voice: str) -> np.ndarray:
    """Read ``text`` with flite's ``voice``; mono float64 at 16 kHz, unit active RMS."""
    flite_path()
    return _flite_cached(text, voice).copy()


@functools.lru_cache(maxsize=64)
def _flite_cached(text: str, voice: str) -> np.ndarray:
    exe = flite_path()
    with tempfile.TemporaryDirectory(prefix="vbeam-flite-") as tmp:
        out = Path(tmp) / "say.wav"
        proc = subprocess.run([exe, "-voice", voice, "-t", text, "-o", str(out)],
                              capture_output=True, text=True, check=False)
        if proc.returncode != 0 or not out.is_file():
            raise SimulationError(f"flite failed for voice {voice!r}: {proc.stderr.strip() or proc.returncode}",
                                  hint=f"check `flite -lv` lists {voice}")
        import soundfile as sf

        audio, rate = sf.read(str(out), dtype="float64", always_2d=True)
    return normalise(to_16k(audio[:, 0], rate))


def iter_flite_utterances(n: int, rng: np.random.Generator, voices: tuple[str, ...] = FLITE_VOICES,
                          split: str = "test") -> Iterator[Utterance]:
    """``n`` sentences of ``split`` (``draw_sentences``) read by the ``voices`` in turn."""
    flite_path()
    for i, sentence in enumerate(draw_sentences(n, rng, split)):
        voice = voices[i % len(voices)]
        yield Utterance(voice.replace("-", "_"), reference_words(sentence.text), flite_say(sentence.text, voice),
                        sentence.id)


def flite_utterances(n: int, rng: np.random.Generator, voices: tuple[str, ...] = FLITE_VOICES,
                     split: str = "test") -> list[Utterance]:
    return list(iter_flite_utterances(n, rng, voices, split))


AUDIO_EXT = (".wav", ".flac", ".ogg", ".mp3")


def _read_mono(path: Path) -> np.ndarray | None:
    import soundfile as sf

    try:
        audio, rate = sf.read(str(path), dtype="float64", always_2d=True)
    except (sf.LibsndfileError, RuntimeError, OSError):
        return None
    if audio.shape[0] < FS // 10:
        return None
    return normalise(to_16k(audio.mean(axis=1), rate))


def _kv(path: Path) -> dict[str, str]:
    out: dict[str, str] = {}
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        parts = line.strip().split(maxsplit=1)
        if len(parts) == 2:
            out[parts[0]] = parts[1]
    return out


def corpus_utterances(folder: str | os.PathLike[str], n: int, rng: np.random.Generator) -> list[Utterance]:
    return list(iter_corpus_utterances(folder, n, rng))


def iter_corpus_utterances(folder: str | os.PathLike[str], n: int, rng: np.random.Generator) -> Iterator[Utterance]:
    """``n`` utterances from a Kaldi data dir (``wav.scp`` + ``text`` [+ ``utt2spk``]) or a
    LibriSpeech-style tree (``<spk>/<chapter>/<id>.flac`` + ``*.trans.txt``)."""
    root = Path(folder)
    if not root.is_dir():
        raise UsageError(f"--speech {root}: not a directory",
                         hint="give a Kaldi data dir (wav.scp + text) or a LibriSpeech-style folder")
    items: list[tuple[str, str, Path, str]] = []  # speaker, text, audio path, utterance id
    if (root / "wav.scp").is_file() and (root / "text").is_file():
        scp = _kv(root / "wav.scp")
        text = _kv(root / "text")
        spk = _kv(root / "utt2spk") if (root / "utt2spk").is_file() else {}
        for utt, where in scp.items():
            path = Path(where) if Path(where).is_absolute() else root / where
            if utt in text and path.suffix.lower() in AUDIO_EXT and path.is_file():
                items.append((spk.get(utt, utt.split("-")[0]), text[utt], path, utt))
    else:
        for trans in sorted(root.rglob("*.trans.txt")):
            for utt, words in _kv(trans).items():
                for ext in AUDIO_EXT:
                    path = trans.parent / f"{utt}{ext}"
                    if path.is_file():
                        items.append((utt.split("-")[0], words, path, utt))
                        break
    usable: list[tuple[str, str, Path, str]] = []  # cycled (re-read) when the corpus has fewer than n
    for i in rng.permutation(len(items)) if items else []:
        speaker, words, path, utt = items[int(i)]
        audio = _read_mono(path)
        if audio is not None:
            usable.append((re.sub(r"[^A-Za-z0-9_]", "_", speaker), reference_words(words), path, utt))
            yield Utterance(usable[-1][0], usable[-1][1], audio, utt)
        if len(usable) >= n:
            return
    if not usable:
        raise UsageError(
            f"--speech {root}: no usable audio with transcripts found",
            hint="expected wav.scp (utt path) + text (utt words) with readable wav/flac files, "
            "or LibriSpeech folders <spk>/<chapter>/<utt>.flac with <spk>-<chapter>.trans.txt",
        )
    for i in range(len(usable), n):
        speaker, words, path, utt = usable[i % len(usable)]
        audio = _read_mono(path)
        if audio is not None:
            yield Utterance(speaker, words, audio, utt)
