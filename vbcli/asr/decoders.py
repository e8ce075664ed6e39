"""Speech decoders in a registry, and parallel decoding over utterances.

Every decoder turns one utterance (16 kHz mono int16) into a transcript.
``DECODERS`` maps the names accepted by ``--decoder`` to their entries:

* ``pocketsphinx``: CMU PocketSphinx 5 with its bundled US English
  acoustic model, language model and dictionary, or ``hmm``/``lm``/``dict``/
  ``jsgf`` given; the feature front end (noise and cepstral-mean estimates)
  is reset before every utterance, so that results do not depend on the
  order (or the worker) of decoding;
* ``vosk`` and ``faster-whisper``: when the package is importable and a
  local ``model`` directory exists (nothing is ever downloaded);
* ``command``: any external program through a template whose ``{wav}`` is
  replaced by a temporary WAV file of the utterance; its stdout is the
  transcript;
* ``hyp``: no decoding, an existing hypothesis file is scored
  (``vbcli.asr.refs.read_hypotheses``).

``decode_cuts`` runs a decoder over cuts in worker processes, one decoder
per worker created once by the pool initialiser.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import json
import logging
import os
import shlex
import subprocess
import tempfile
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import soundfile as sf

from vbcli.asr.segment import DECODER_RATE_HZ, AudioSource, Cut
from vbcli.errors import DecoderError, UsageError
from vbcli.progress import Progress

LOG = logging.getLogger("vbcli.asr.decoders")


@dataclass(frozen=True)
class DecoderSpec:
    """Which decoder, with which model files (picklable: sent to the workers)."""

    name: str = "pocketsphinx"
    hmm: str | None = None
    lm: str | None = None
    dictionary: str | None = None
    jsgf: str | None = None
    model: str | None = None
    command: str | None = None
    hyp: str | None = None

    def describe(self) -> dict[str, Any]:
        """Name and model paths (defaults resolved) for the score file; for a model made by
        ``vbeam adapt``, ``hmm_manifest``: its manifest's hash and summary."""
        out: dict[str, Any] = {"name": self.name}
        if self.name == "pocketsphinx":
            out.update(pocketsphinx_paths(self))
            from vbcli.asr.adapt import model_summary

            adapted = model_summary(str(out["hmm"]))
            if adapted is not None:
                out["hmm_manifest"] = adapted
        for f in fields(self):
            value = getattr(self, f.name)
            key = "dict" if f.name == "dictionary" else f.name
            if key != "name" and value is not None and key not in out:
                out[key] = value
        return out


class Decoder(Protocol):
    def decode(self, pcm: np.ndarray) -> str: ...


@dataclass(frozen=True)
class DecoderInfo:
    summary: str
    check: Callable[[DecoderSpec], None]
    load: Callable[[DecoderSpec], Decoder] | None  # None: no audio is decoded (``hyp``)

    @property
    def needs_audio(self) -> bool:
        return self.load is not None


# --------------------------------------------------------------------------- pocketsphinx


def pocketsphinx_paths(spec: DecoderSpec) -> dict[str, str | None]:
    """The model files PocketSphinx will use: those given, else its bundled en-us model."""
    import pocketsphinx

    base = Path(pocketsphinx.get_model_path()) / "en-us"
    lm = spec.lm if spec.lm or spec.jsgf else str(base / "en-us.lm.bin")
    return {
        "hmm": spec.hmm or str(base / "en-us"),
        "lm": lm,
        "dict": spec.dictionary or str(base / "cmudict-en-us.dict"),
        "jsgf": spec.jsgf,
    }


def _check_pocketsphinx(spec: DecoderSpec) -> None:
    if importlib.util.find_spec("pocketsphinx") is None:
        raise DecoderError("the pocketsphinx decoder needs the pocketsphinx package", hint="pip install pocketsphinx")
    if spec.lm and spec.jsgf:
        raise UsageError("give either --lm or --jsgf, not both")
    paths = pocketsphinx_paths(spec)
    if not Path(str(paths["hmm"])).is_dir():
        raise DecoderError(
            f"{paths['hmm']}: acoustic model directory not found",
            hint="--hmm takes a PocketSphinx acoustic model directory (with mdef, means, variances...)",
        )
    for key in ("lm", "dict", "jsgf"):
        value = paths[key]
        if value is not None and not Path(value).is_file():
            raise DecoderError(f"{value}: {key} file not found (--{key})")


class PocketSphinxDecoder:
    def __init__(self, spec: DecoderSpec) -> None:
        import pocketsphinx

        paths = pocketsphinx_paths(spec)
        kwargs: dict[str, Any] = {"hmm": paths["hmm"], "dict": paths["dict"], "loglevel": "FATAL",
                                  "samprate": DECODER_RATE_HZ}
        if paths["jsgf"]:
            kwargs["jsgf"] = paths["jsgf"]
        else:
            kwargs["lm"] = paths["lm"]
        try:
            self._decoder = pocketsphinx.Decoder(**kwargs)
        except (RuntimeError, ValueError) as exc:
            raise DecoderError(f"pocketsphinx cannot load its model ({paths}): {exc}") from exc
    def decode(self, pcm: np.ndarray) -> str:
        d = self._decoder
        d.reinit_feat()  # forget the previous utterance's noise and cepstral-mean estimates
        d.start_utt()
        d.process_raw(np.ascontiguousarray(pcm, dtype="<i2").tobytes(), no_search=False, full_utt=True)
        d.end_utt()
        hyp = d.hyp()
        return hyp.hypstr if hyp is not None else ""


# --------------------------------------------------------------------------- vosk, faster-whisper


def _check_package_and_model(package: str, pip_name: str, spec: DecoderSpec) -> None:
    if importlib.util.find_spec(package) is None:
        raise DecoderError(
            f"the {spec.name} decoder needs the {pip_name} package, which is not installed",
            hint=f"pip install {pip_name}, put a model in a local directory and pass --model DIR "
            "(vbeam never downloads models); or use --decoder pocketsphinx",
        )
    if not spec.model:
        raise UsageError(f"the {spec.name} decoder needs --model DIR (a local model directory)")
    if not Path(spec.model).is_dir():
        raise DecoderError(f"{spec.model}: model directory not found (--model)")


class VoskDecoder:
    def __init__(self, spec: DecoderSpec) -> None:
        vosk = importlib.import_module("vosk")
        vosk.SetLogLevel(-1)
        try:
            self._model = vosk.Model(str(spec.model))
        except Exception as exc:  # vosk raises a bare Exception for unusable models
            raise DecoderError(f"{spec.model}: vosk cannot load this model: {exc}") from exc
        self._vosk = vosk

    def decode(self, pcm: np.ndarray) -> str:
        rec = self._vosk.KaldiRecognizer(self._model, DECODER_RATE_HZ)
        rec.AcceptWaveform(np.ascontiguousarray(pcm, dtype="<i2").tobytes())
        return str(json.loads(rec.FinalResult()).get("text", ""))


class WhisperDecoder:
    def __init__(self, spec: DecoderSpec) -> None:
        fw = importlib.import_module("faster_whisper")
        try:
            self._model = fw.WhisperModel(str(spec.model), device="cpu", compute_type="int8", cpu_threads=1)
        except Exception as exc:  # ctranslate2 raises RuntimeError/ValueError/OSError
            raise DecoderError(f"{spec.model}: faster-whisper cannot load this model: {exc}") from exc

    def decode(self, pcm: np.ndarray) -> str:
        audio = pcm.astype(np.float32) / 32768.0
        segments, _info = self._model.transcribe(audio, language="en", beam_size=5)
        return " ".join(s.text.strip() for s in segments)


# --------------------------------------------------------------------------- external command


def _check_command(spec: DecoderSpec) -> None:
    if not spec.command or "{wav}" not in spec.command:
        raise UsageError("the command decoder needs --command 'PROGRAM ... {wav} ...' ({wav}: the utterance's WAV file)")
    try:
        argv = shlex.split(spec.command)
    except ValueError as exc:
        raise UsageError(f"--command {spec.command!r}: {exc}") from exc
    if not argv:
        raise UsageError("--command is empty")


class CommandDecoder:
    def __init__(self, spec: DecoderSpec) -> None:
        self.template = str(spec.command)
        self._tmp = tempfile.mkdtemp(prefix="vbeam-decode-")

    def decode(self, pcm: np.ndarray) -> str:
        wav = os.path.join(self._tmp, "utt.wav")
        sf.write(wav, pcm, DECODER_RATE_HZ, subtype="PCM_16")
        argv = shlex.split(self.template.replace("{wav}", shlex.quote(wav)))
        try:
            proc = subprocess.run(argv, capture_output=True, text=True, check=False)
        except FileNotFoundError as exc:
            raise DecoderError(f"--command: program {argv[0]!r} not found") from exc
        finally:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(wav)
        if proc.returncode != 0:
            tail = " | ".join(proc.stderr.strip().splitlines()[-3:])
            raise DecoderError(f"--command {self.template!r} exited with status {proc.returncode}: {tail}")
        return " ".join(proc.stdout.split())


def _check_hyp(spec: DecoderSpec) -> None:
    if not spec.hyp:
        raise UsageError("the hyp decoder needs --hyp FILE (Kaldi 'utt words' or trn 'words (id)')")
    if not Path(spec.hyp).is_file():
        raise DecoderError(f"{spec.hyp}: hypothesis file not found (--hyp)")


DECODERS: dict[str, DecoderInfo] = {
    "pocketsphinx": DecoderInfo("CMU PocketSphinx 5 (bundled en-us model by default)", _check_pocketsphinx,
                                PocketSphinxDecoder),
    "vosk": DecoderInfo("Vosk (Kaldi) with a local --model DIR", lambda s: _check_package_and_model("vosk", "vosk", s),
                        VoskDecoder),
    "faster-whisper": DecoderInfo(
        "faster-whisper (CTranslate2) with a local --model DIR",
        lambda s: _check_package_and_model("faster_whisper", "faster-whisper", s), WhisperDecoder,
    ),
    "command": DecoderInfo("an external program: --command 'prog {wav}' prints the transcript", _check_command,
                           CommandDecoder),
    "hyp": DecoderInfo("no decoding: score --hyp FILE", _check_hyp, None),
}


def check_decoder(spec: DecoderSpec) -> DecoderInfo:
    """The registry entry, after checking that its package and model files are there."""
    info = DECODERS.get(spec.name)
    if info is None:
        raise UsageError(f"unknown decoder {spec.name!r}", hint=f"choose one of {', '.join(sorted(DECODERS))}")
    info.check(spec)
    return info


def load_decoder(spec: DecoderSpec) -> Decoder:
    info = check_decoder(spec)
    if info.load is None:
        raise UsageError(f"the {spec.name} decoder does not decode audio")
    return info.load(spec)


# --------------------------------------------------------------------------- parallel decoding

_WORKER: dict[str, Decoder] = {}


def _init_worker(spec: DecoderSpec) -> None:
    _WORKER["decoder"] = load_decoder(spec)


def _decode_in_worker(pcm: np.ndarray) -> str:
    return _WORKER["decoder"].decode(pcm)


def decode_cuts(
    spec: DecoderSpec, source: AudioSource, cuts: Sequence[Cut], jobs: int = 1, progress: Progress | None = None
) -> list[str]:
    """Transcripts of ``cuts`` in order; ``jobs`` worker processes (1: in this process).

    At most ``2 * jobs`` utterances are in flight, so memory does not grow
    with the number of utterances.
    """
    total = sum(c.stop - c.start for c in cuts) / source.rate
    done_s = 0.0
    if jobs <= 1 or len(cuts) <= 1:
        decoder = load_decoder(spec)
        out = []
        for c in cuts:
            out.append(decoder.decode(source.pcm16(c)))
            done_s += (c.stop - c.start) / source.rate
            if progress:
                progress(round(done_s, 1), round(total, 1))
        return out
    check_decoder(spec)
    results: list[str | None] = [None] * len(cuts)
    todo = iter(enumerate(cuts))
    try:
        with ProcessPoolExecutor(max_workers=min(jobs, len(cuts)), initializer=_init_worker, initargs=(spec,)) as pool:
            pending: dict[Future[str], int] = {}

            def submit() -> None:
                for i, c in todo:
                    pending[pool.submit(_decode_in_worker, source.pcm16(c))] = i
                    return

            for _ in range(2 * jobs):
                submit()
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    i = pending.pop(fut)
                    results[i] = fut.result()
                    done_s += (cuts[i].stop - cuts[i].start) / source.rate
                    if progress:
                        progress(round(done_s, 1), round(total, 1))
                    submit()
    except BrokenProcessPool as exc:
        raise DecoderError(
            f"a {spec.name} decoding worker died", hint="run with --jobs 1 to see the decoder's own error"
        ) from exc
    return [r or "" for r in results]
