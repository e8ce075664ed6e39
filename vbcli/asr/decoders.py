"""The speech decoders in a registry, and parallel decoding over utterances.

Every decoder turns one utterance (16 kHz mono int16) into a transcript.
``DECODERS`` maps the names accepted by ``--decoder`` to their entries (name,
summary, options); the implementations are in ``vbcli.asr.recognisers``,
imported only to decode:

* ``pocketsphinx``: CMU PocketSphinx 5 with its bundled en-us model, or the
  ``--hmm``/``--lm``/``--dict``/``--jsgf`` files given;
* ``vosk`` and ``faster-whisper``: when the package is importable and a local
  ``--model`` directory exists (nothing is ever downloaded);
* ``command``: any external program (``--command 'prog {wav}'``), its stdout
  is the transcript;
* ``hyp``: no decoding, an existing hypothesis file is scored (``--hyp``).

A ``DecoderSpec`` is a decoder's name and options (picklable: sent to the
workers).  ``check_decoder`` refuses options the decoder does not take and runs
its cheap checks once; ``decode_cuts`` runs a decoder over cuts in worker
processes, one decoder per worker created once by the pool initialiser.
docs/extending.md: adding a decoder.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from vbcli.errors import DecoderError, UsageError
from vbcli.progress import Progress
from vbcli.registry import Entry, Option, Registry, resolve_factory

if TYPE_CHECKING:
    import numpy as np

    from vbcli.asr.segment import AudioSource, Cut

LOG = logging.getLogger("vbcli.asr.decoders")
IMPL = "vbcli.asr.recognisers"


@dataclass(frozen=True)
class DecoderEntry(Entry):
    """A decoder: its factory builds the decoder (``Decoder``), or for one that needs no audio
    (``needs_audio`` false) the hypotheses (``Hypotheses``)."""

    needs_audio: bool = True
    check: str = ""  # "module:function": cheap checks of the options, run once before any worker
    describe: str = ""  # "module:function": what the decoder resolves the options to (model files)

    def run_check(self, options: Mapping[str, Any]) -> None:
        """Refuse options the decoder does not take; then its ``check``."""
        values = self.resolve(options)
        if self.check:
            resolve_factory(self.check)(**values)

    def resolved(self, options: Mapping[str, Any]) -> dict[str, Any]:
        """``describe``'s fields for ``options`` (none without a ``describe`` function)."""
        if not self.describe:
            return {}
        described: dict[str, Any] = resolve_factory(self.describe)(**self.resolve(options))
        return described


MODEL = Option("model", Path, help="local model directory.", metavar="DIR")

DECODERS: Registry[DecoderEntry] = Registry("decoder", "--decoder", [
    DecoderEntry(
        "pocketsphinx", "CMU PocketSphinx 5 (bundled en-us model by default)", f"{IMPL}:PocketSphinxDecoder", (
            Option("hmm", Path, help="acoustic model directory.", metavar="DIR"),
            Option("lm", Path, help="language model file (vbeam lm makes the task model).", metavar="FILE"),
            Option("dictionary", Path, help="pronunciation dictionary.", flag="--dict", metavar="FILE"),
            Option("jsgf", Path, help="JSGF grammar (instead of --lm).", metavar="FILE"),
        ), check=f"{IMPL}:check_pocketsphinx", describe=f"{IMPL}:describe_pocketsphinx"),
    DecoderEntry("vosk", "Vosk (Kaldi) with a local --model DIR", f"{IMPL}:VoskDecoder", (MODEL,),
                 check=f"{IMPL}:check_vosk"),
    DecoderEntry("faster-whisper", "faster-whisper (CTranslate2) with a local --model DIR", f"{IMPL}:WhisperDecoder",
                 (MODEL,), check=f"{IMPL}:check_whisper"),
    DecoderEntry("command", "an external program: --command 'prog {wav}' prints the transcript",
                 f"{IMPL}:CommandDecoder", (
                     Option("command", str, help="e.g. 'mydecoder {wav}': prints the transcript on stdout.",
                            metavar="TEMPLATE"),
                 ), check=f"{IMPL}:check_command"),
    DecoderEntry("hyp", "no decoding: score --hyp FILE", f"{IMPL}:HypothesisFile", (
        Option("hyp", Path, help="hypothesis file (Kaldi 'utt words' or trn).", metavar="FILE"),
    ), needs_audio=False, check=f"{IMPL}:check_hyp"),
])


@dataclass(frozen=True, init=False)
class DecoderSpec:
    """Which decoder, with which options (picklable: sent to the workers)."""

    name: str
    options: Mapping[str, Any] = field(hash=False)  # by option name; None values dropped

    def __init__(self, name: str = "pocketsphinx", **options: Any) -> None:
        object.__setattr__(self, "name", name)
        object.__setattr__(self, "options", {k: v for k, v in options.items() if v is not None})

    def describe(self) -> dict[str, Any]:
        """Name, the files the decoder uses (defaults resolved) and the options given, for the score file."""
        entry = DECODERS.entry(self.name)
        out: dict[str, Any] = {"name": self.name, **entry.resolved(self.options)}
        for option in entry.options:
            value = self.options.get(option.name)
            if value is not None and option.key not in out:
                out[option.key] = value
        return out


class Decoder(Protocol):
    def decode(self, pcm: np.ndarray) -> str: ...


class Hypotheses(Protocol):
    """What a decoder that needs no audio gives: the hypotheses, by utterance id."""

    @property
    def where(self) -> str: ...

    def hypotheses(self) -> dict[str, str]: ...


def pocketsphinx_paths(spec: DecoderSpec) -> dict[str, str | None]:
    """The model files PocketSphinx uses for ``spec``: those given, else its bundled en-us model."""
    from vbcli.asr.recognisers import pocketsphinx_files

    return pocketsphinx_files(**spec.options)


def check_decoder(spec: DecoderSpec) -> DecoderEntry:
    """The registry entry, after checking its options, package and model files."""
    entry = DECODERS.entry(spec.name)
    entry.run_check(spec.options)
    return entry


def load_decoder(spec: DecoderSpec) -> Decoder:
    entry = check_decoder(spec)
    if not entry.needs_audio:
        raise UsageError(f"the {spec.name} decoder does not decode audio")
    decoder: Decoder = entry.build(**spec.options)
    return decoder


def load_hypotheses(spec: DecoderSpec) -> Hypotheses:
    """The hypotheses of a decoder that needs no audio (``hyp``)."""
    entry = check_decoder(spec)
    if entry.needs_audio:
        raise UsageError(f"the {spec.name} decoder decodes audio; it reads no hypotheses")
    hypotheses: Hypotheses = entry.build(**spec.options)
    return hypotheses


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
