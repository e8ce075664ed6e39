"""The speech decoders of ``vbcli.asr.decoders.DECODERS``: each turns one utterance into a transcript.

* ``PocketSphinxDecoder``: CMU PocketSphinx 5 with its bundled US English
  acoustic model, language model and dictionary, or ``hmm``/``lm``/``dictionary``/
  ``jsgf`` given; the feature front end (noise and cepstral-mean estimates)
  is reset before every utterance, so that results do not depend on the
  order (or the worker) of decoding;
* ``VoskDecoder`` and ``WhisperDecoder``: when the package is importable and a
  local ``model`` directory exists (nothing is ever downloaded);
* ``CommandDecoder``: any external program through a template whose ``{wav}`` is
  replaced by a temporary WAV file of the utterance; its stdout is the
  transcript;
* ``HypothesisFile``: no decoding, an existing hypothesis file is scored.

The ``check_*`` functions are the entries' cheap checks (packages, model
files), run once before any worker starts; ``pocketsphinx_files`` resolves
the model files a score file records.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
import shlex
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import soundfile as sf

from vbcli.asr.models import model_summary
from vbcli.asr.refs import read_hypotheses
from vbcli.asr.segment import DECODER_RATE_HZ
from vbcli.errors import DecoderError, UsageError

# --------------------------------------------------------------------------- pocketsphinx


def pocketsphinx_files(hmm: str | None = None, lm: str | None = None, dictionary: str | None = None,
                       jsgf: str | None = None) -> dict[str, str | None]:
    """The model files PocketSphinx will use: those given, else its bundled en-us model (what the
    score file records)."""
    import pocketsphinx

    base = Path(pocketsphinx.get_model_path()) / "en-us"
    return {
        "hmm": hmm or str(base / "en-us"),
        "lm": lm if lm or jsgf else str(base / "en-us.lm.bin"),
        "dict": dictionary or str(base / "cmudict-en-us.dict"),
        "jsgf": jsgf,
    }


def describe_pocketsphinx(hmm: str | None = None, lm: str | None = None, dictionary: str | None = None,
                          jsgf: str | None = None) -> dict[str, Any]:
    """What a score file records: the model files (``pocketsphinx_files``); for a model made by
    ``vbeam adapt``, ``hmm_manifest``: its manifest's summary and the model files' hashes."""
    out: dict[str, Any] = pocketsphinx_files(hmm, lm, dictionary, jsgf)
    adapted = model_summary(str(out["hmm"]))
    if adapted is not None:
        out["hmm_manifest"] = adapted
    return out


def check_pocketsphinx(hmm: str | None = None, lm: str | None = None, dictionary: str | None = None,
                       jsgf: str | None = None) -> None:
    if importlib.util.find_spec("pocketsphinx") is None:
        raise DecoderError("the pocketsphinx decoder needs the pocketsphinx package", hint="pip install pocketsphinx")
    if lm and jsgf:
        raise UsageError("give either --lm or --jsgf, not both")
    paths = pocketsphinx_files(hmm, lm, dictionary, jsgf)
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
    def __init__(self, hmm: str | None = None, lm: str | None = None, dictionary: str | None = None,
                 jsgf: str | None = None) -> None:
        import pocketsphinx

        paths = pocketsphinx_files(hmm, lm, dictionary, jsgf)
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


def _check_package_and_model(name: str, package: str, pip_name: str, model: str | None) -> None:
    if importlib.util.find_spec(package) is None:
        raise DecoderError(
            f"the {name} decoder needs the {pip_name} package, which is not installed",
            hint=f"pip install {pip_name}, put a model in a local directory and pass --model DIR "
            "(vbeam never downloads models); or use --decoder pocketsphinx",
        )
    if not model:
        raise UsageError(f"the {name} decoder needs --model DIR (a local model directory)")
    if not Path(model).is_dir():
        raise DecoderError(f"{model}: model directory not found (--model)")


def check_vosk(model: str | None = None) -> None:
    _check_package_and_model("vosk", "vosk", "vosk", model)


def check_whisper(model: str | None = None) -> None:
    _check_package_and_model("faster-whisper", "faster_whisper", "faster-whisper", model)


class VoskDecoder:
    def __init__(self, model: str | None = None) -> None:
        vosk = importlib.import_module("vosk")
        vosk.SetLogLevel(-1)
        try:
            self._model = vosk.Model(str(model))
        except Exception as exc:  # vosk raises a bare Exception for unusable models
            raise DecoderError(f"{model}: vosk cannot load this model: {exc}") from exc
        self._vosk = vosk

    def decode(self, pcm: np.ndarray) -> str:
        rec = self._vosk.KaldiRecognizer(self._model, DECODER_RATE_HZ)
        rec.AcceptWaveform(np.ascontiguousarray(pcm, dtype="<i2").tobytes())
        return str(json.loads(rec.FinalResult()).get("text", ""))


class WhisperDecoder:
    def __init__(self, model: str | None = None) -> None:
        fw = importlib.import_module("faster_whisper")
        try:
            self._model = fw.WhisperModel(str(model), device="cpu", compute_type="int8", cpu_threads=1)
        except Exception as exc:  # ctranslate2 raises RuntimeError/ValueError/OSError
            raise DecoderError(f"{model}: faster-whisper cannot load this model: {exc}") from exc

    def decode(self, pcm: np.ndarray) -> str:
        audio = pcm.astype(np.float32) / 32768.0
        segments, _info = self._model.transcribe(audio, language="en", beam_size=5)
        return " ".join(s.text.strip() for s in segments)


# --------------------------------------------------------------------------- external command


def check_command(command: str | None = None) -> None:
    if not command or "{wav}" not in command:
        raise UsageError("the command decoder needs --command 'PROGRAM ... {wav} ...' ({wav}: the utterance's WAV file)")
    try:
        argv = shlex.split(command)
    except ValueError as exc:
        raise UsageError(f"--command {command!r}: {exc}") from exc
    if not argv:
        raise UsageError("--command is empty")


class CommandDecoder:
    """Each utterance is written to a WAV file in a temporary folder of its own, removed (with
    anything the program left beside the WAV) as soon as the program has run: no folder outlives a
    decode, whichever process (the command's or a ``--jobs`` worker) made the decoder."""

    def __init__(self, command: str | None = None) -> None:
        self.template = str(command)

    def decode(self, pcm: np.ndarray) -> str:
        with tempfile.TemporaryDirectory(prefix="vbeam-decode-") as tmp:
            wav = os.path.join(tmp, "utt.wav")
            sf.write(wav, pcm, DECODER_RATE_HZ, subtype="PCM_16")
            argv = shlex.split(self.template.replace("{wav}", shlex.quote(wav)))
            try:
                proc = subprocess.run(argv, capture_output=True, text=True, check=False)
            except FileNotFoundError as exc:
                raise DecoderError(f"--command: program {argv[0]!r} not found") from exc
        if proc.returncode != 0:
            tail = " | ".join(proc.stderr.strip().splitlines()[-3:])
            raise DecoderError(f"--command {self.template!r} exited with status {proc.returncode}: {tail}")
        return " ".join(proc.stdout.split())


def check_hyp(hyp: str | None = None) -> None:
    if not hyp:
        raise UsageError("the hyp decoder needs --hyp FILE (Kaldi 'utt words' or trn 'words (id)')")
    if not Path(hyp).is_file():
        raise DecoderError(f"{hyp}: hypothesis file not found (--hyp)")


@dataclass(frozen=True)
class HypothesisFile:
    """The ``hyp`` decoder: nothing is decoded, the hypotheses are a file's (``read_hypotheses``)."""

    hyp: str

    @property
    def where(self) -> str:
        return self.hyp

    def hypotheses(self) -> dict[str, str]:
        return read_hypotheses(self.hyp)
