"""Test material: flite speech and small takes built with vbcli.take."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from scipy.signal import resample_poly

from vbcli.geometry import load_geometry
from vbcli.take import (
    AUDIO_FILE,
    AudioStream,
    BeamStream,
    ReferencesStream,
    Source,
    create_take,
    file_ref,
    new_manifest,
    write_manifest,
)

FLITE = shutil.which("flite")
RATE = 16000
needs_flite = pytest.mark.skipif(FLITE is None, reason="flite is not installed (Debian package flite)")

SENTENCES = [
    ("alice-001", "the quick brown fox jumps over the lazy dog"),
    ("alice-002", "she sells sea shells by the sea shore"),
    ("bob-003", "please call stella and ask her to bring these things with her from the store"),
]


def synth(text: str, workdir: Path, voice: str = "slt") -> np.ndarray:
    """flite speech as float64 at 16 kHz."""
    wav = workdir / "flite.wav"
    subprocess.run([str(FLITE), "-voice", voice, "-t", text, "-o", str(wav)], check=True)
    x, rate = sf.read(str(wav), dtype="float64")
    if rate != RATE:
        g = np.gcd(rate, RATE)
        x = resample_poly(x, RATE // g, rate // g)
    return np.asarray(x)


def speech_corpus(workdir: Path, sentences=SENTENCES, pause_s: float = 0.6):
    """One signal with the sentences separated by silence, and (utt, text, start_s, end_s) rows."""
    parts = [np.zeros(int(pause_s * RATE))]
    rows = []
    pos = parts[0].size
    for utt, text in sentences:
        x = synth(text, workdir)
        rows.append((utt, text, pos / RATE, (pos + x.size) / RATE))
        parts += [x, np.zeros(int(pause_s * RATE))]
        pos += x.size + int(pause_s * RATE)
    return np.concatenate(parts), rows


def write_refs(directory: Path, rows, rec: str = "rec1", segments: bool = True) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "text").write_text("".join(f"{u} {t}\n" for u, t, *_ in rows))
    (directory / "utt2spk").write_text("".join(f"{u} {u.split('-')[0]}\n" for u, *_ in rows))
    if segments:
        (directory / "segments").write_text("".join(f"{u} {rec} {s:.3f} {e:.3f}\n" for u, _, s, e in rows))


def make_take(path: Path, audio: np.ndarray, rows, beams: dict[str, np.ndarray] | None = None,
              segments: bool = True) -> Path:
    """A take with ``audio.wav`` ((channels, samples)), ``refs/`` and ``beams/<name>.wav``."""
    audio = np.atleast_2d(audio)
    with create_take(path) as tmp:
        sf.write(str(tmp / AUDIO_FILE), audio.T, RATE, subtype="PCM_16")
        write_refs(tmp / "refs", rows, segments=segments)
        beam_streams = {}
        for name, sig in (beams or {}).items():
            (tmp / "beams").mkdir(exist_ok=True)
            sf.write(str(tmp / f"beams/{name}.wav"), sig, RATE, subtype="PCM_16")
            (tmp / f"beams/{name}.json").write_text(json.dumps({"schema": "vbeam.beam", "version": "1.0",
                                                                "method": name, "parameters": {}}))
            beam_streams[name] = BeamStream(name, file_ref(tmp, f"beams/{name}.wav"),
                                            file_ref(tmp, f"beams/{name}.json"), RATE, sig.size, "PCM_16")
        geometry = load_geometry("kinect")
        manifest = new_manifest(geometry, Source("simulation"), 1_700_000_000_000_000_000).with_streams(
            audio=AudioStream(file_ref(tmp, AUDIO_FILE), RATE, audio.shape[0], audio.shape[1], "PCM_16",
                              1_700_000_000_000_000_000),
            references=ReferencesStream(
                file_ref(tmp, "refs/text"), len(rows),
                file_ref(tmp, "refs/segments") if segments else None, file_ref(tmp, "refs/utt2spk"),
            ),
            beams=beam_streams,
        )
        write_manifest(tmp, manifest)
    return path
