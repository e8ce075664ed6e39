"""Scoring on takes: which audio and references of a take, storing a score in it, collecting scores.

No maths here: ``resolve_audio`` turns a take's beam or channel (or a WAV) into
a path, ``load_references`` reads ``--refs`` or the take's ``refs/`` (the Kaldi
and STM readers are ``vbcli.kaldi``), ``store_score`` writes
``scores/<system>.json`` and records it in ``take.json``, and
``collect_scores`` gathers score files for ``compare`` and ``report``
(``compare_scores``, ``report_scores``).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from vbcli.asr.compare import Comparison, compare_all
from vbcli.asr.evaluate import ScoreFile, read_score
from vbcli.asr.refs import Utterance, build_references, read_stm
from vbcli.asr.report import Report, build_report
from vbcli.asr.segment import AudioSource
from vbcli.errors import TakeError, UsageError
from vbcli.fsio import write_text
from vbcli.kaldi import read_kaldi_map, read_segments
from vbcli.take import SCORES_DIR, ScoreStream, Take, is_take, provenance

LOG = logging.getLogger("vbcli.asr.pipeline")


@dataclass(frozen=True)
class AudioChoice:
    path: str
    channel: int | None  # 0-based
    system: str  # default system name
    take: Take | None = None


def resolve_audio(target: str, beam: str | None, channel: int | None) -> AudioChoice:
    """A take's beam or raw channel, or a WAV file / ``-``; ``channel`` is 1-based."""
    if beam is not None and channel is not None:
        raise UsageError("give either --beam NAME or --channel N, not both")
    if target != "-" and Path(target).is_dir():
        if not is_take(target):
            raise TakeError(f"{target}: a directory without take.json", hint="pass a take or a WAV file")
        take = Take.open(target)
        beams = take.manifest.streams.beams
        if beam is not None:
            if beam not in beams:
                have = ", ".join(sorted(beams)) or "none"
                raise UsageError(f"{target}: the take has no beam {beam!r} (beams: {have})",
                                 hint=f"make it with: vbeam beamform {target} --method {beam}")
            return AudioChoice(str(take.file(beams[beam].audio.path)), None, beam, take)
        if channel is not None:
            audio = take.require("audio", "the take has no array audio; make one with vbeam extract")
            return AudioChoice(str(take.file(audio.file.path)), channel - 1, f"ch{channel}", take)
        raise UsageError(
            f"{target}: say which audio of the take to score: --beam NAME "
            f"(beams: {', '.join(sorted(beams)) or 'none'}) or --channel N"
        )
    if beam is not None:
        raise UsageError("--beam NAME needs a take directory, not an audio file")
    stem = "stdin" if target == "-" else Path(target).stem
    return AudioChoice(target, None if channel is None else channel - 1, stem if channel is None else f"{stem}-ch{channel}")


def audio_identity(target: str) -> dict[str, Any]:
    """What a score records of audio it does not decode (the hyp decoder's): name, hash and size."""
    source = AudioSource(target, channel=0)  # opens and hashes it; no channel is scored
    return {"path": source.name, "sha256": source.sha256, "sample_rate_hz": source.rate,
            "samples": source.samples, "channels": source.channels}


def load_references(
    take: Take | None, refs: str | None, segments: str | None, utt2spk: str | None, use_segments: bool = True
) -> tuple[list[Utterance], dict[str, Any]]:
    """References from ``--refs`` (Kaldi directory, Kaldi text file or ``.stm``) or the take's ``refs/``."""
    paths: dict[str, str | None] = {"text": None, "segments": segments, "utt2spk": utt2spk}
    if refs is not None:
        ref_path = Path(refs)
        if ref_path.suffix.lower() == ".stm":
            utts = read_stm(ref_path)
            if not use_segments:
                utts = [Utterance(u.id, u.spk, u.text) for u in utts]
            return utts, {"stm": str(ref_path)}
        if ref_path.is_dir():
            paths["text"] = str(ref_path / "text")
            for name in ("segments", "utt2spk"):
                if paths[name] is None and (ref_path / name).is_file():
                    paths[name] = str(ref_path / name)
        else:
            paths["text"] = str(ref_path)
    elif take is not None:
        stream = take.require("references", "give --refs DIR, or add refs/ to the take (vbeam extract)")
        paths["text"] = str(take.file(stream.text.path))
        for name in ("segments", "utt2spk"):
            ref = getattr(stream, name)
            if paths[name] is None and ref is not None:
                paths[name] = str(take.file(ref.path))
    else:
        raise UsageError("no references: give --refs (a Kaldi directory, a Kaldi text file or an STM file)")
    if not use_segments:
        paths["segments"] = None
    for name, value in paths.items():
        if value is not None and not Path(value).exists():
            raise TakeError(f"{value}: reference {name} file not found")
    text = read_kaldi_map(Path(str(paths["text"])))
    segs = read_segments(Path(paths["segments"])) if paths["segments"] else None
    spk = read_kaldi_map(Path(paths["utt2spk"])) if paths["utt2spk"] else None
    return build_references(text, segs, spk, str(paths["text"])), {k: v for k, v in paths.items() if v}


def select_speakers(utts: list[Utterance], speakers: tuple[str, ...],
                    where: str) -> tuple[list[Utterance], list[Utterance]]:
    """(the utterances of ``speakers``, the others), each in their order; no ``speakers``: all of
    them and none left out.  Every speaker named must have an utterance.

    Raises ``UsageError`` naming a speaker without utterances in ``where`` and the speakers there.
    """
    if not speakers:
        return utts, []
    present = sorted({u.spk for u in utts})
    absent = [s for s in speakers if s not in present]
    if absent:
        raise UsageError(f"--speaker {absent[0]}: no utterance of that speaker in {where}",
                         hint=f"its speakers: {', '.join(present)}")
    wanted = set(speakers)
    return [u for u in utts if u.spk in wanted], [u for u in utts if u.spk not in wanted]


def store_score(take: Take, system: str, document: dict[str, Any], overwrite: bool,
                parameters: dict[str, Any], inputs: list[str]) -> Path:
    """Write ``scores/<system>.json`` and record a ScoreStream and provenance in the manifest."""
    if "/" in system or system.startswith("."):
        raise UsageError(f"system name {system!r} cannot be a file name", hint="use --system NAME without '/'")
    rel = f"{SCORES_DIR}/{system}.json"
    write_text(take.file(rel), json.dumps(document, indent=2) + "\n", overwrite=overwrite)
    totals = document["totals"]
    stream = ScoreStream(file=take.ref(rel), system=system, wer=totals["wer_percent"] / 100.0,
                         words=int(totals["words"]), made_by="score")
    take.update(
        lambda m: m.with_streams(scores={**m.streams.scores, system: stream}),
        provenance("score", parameters, inputs),
    )
    return take.file(rel)


def collect_scores(paths: tuple[str, ...]) -> list[ScoreFile]:
    """Score files given directly, or every ``scores/*.json`` of the takes given."""
    out: list[ScoreFile] = []
    for p in paths:
        if Path(p).is_dir():
            found = sorted((Path(p) / SCORES_DIR).glob("*.json"))
            if not found:
                raise TakeError(f"{p}: no scores/*.json", hint=f"score it first: vbeam score {p} --beam NAME")
            for f in found:
                sf = read_score(f)
                out.append(sf if sf.condition else _with_condition(sf, Path(p).name))
        else:
            out.append(read_score(p))
    return out


def _with_condition(sf: ScoreFile, condition: str) -> ScoreFile:
    return replace(sf, condition=condition)


def compare_scores(inputs: tuple[str, ...], resamples: int = 1000, seed: int = 0) -> list[Comparison]:
    """Every score of ``inputs`` (files, or takes' scores/) compared with the first, the baseline."""
    scores = collect_scores(inputs)
    if len(scores) < 2:
        found = f"only {scores[0].path} (system {scores[0].system})" if scores else "none"
        raise UsageError(f"compare needs a baseline and at least one system to compare with it; found {found}",
                         hint="give two or more score files (or takes with scores/*.json): BASELINE.json SYSTEM.json...")
    return compare_all(scores, resamples, seed)


def report_scores(inputs: tuple[str, ...], baseline: str = "beamformit", resamples: int = 1000,
                  seed: int = 0, pairs: Sequence[tuple[str, str]] | None = None) -> Report:
    """The methods x conditions report of every score of ``inputs`` (files, or takes' scores/);
    ``pairs``: the method pairs of the pooled tests (``build_report``)."""
    if not inputs:
        raise UsageError("give score JSON files or takes")
    return build_report(collect_scores(inputs), baseline, resamples, seed, pairs)
