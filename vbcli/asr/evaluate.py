"""From audio and references to a score document (schema ``vbeam.score`` 1.1).

``evaluate`` cuts the audio (by segments, else by energy), decodes every
utterance (or reads the hypotheses of the ``hyp`` decoder), scores with the
one normalisation and adds the bootstrap interval.  ``score_document``
turns the result into the JSON stored as ``scores/<system>.json``;
``read_score`` reads it back for ``compare`` and ``report``.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vbcli import __version__
from vbcli.asr.decoders import DecoderSpec, check_decoder, decode_cuts, load_hypotheses
from vbcli.asr.normalise import Normalisation
from vbcli.asr.refs import Utterance, match_hypotheses
from vbcli.asr.scoring import Score, UttScore, score_utterances
from vbcli.asr.segment import AudioSource, cut_by_energy, cut_by_segments
from vbcli.asr.stats import Interval, bootstrap_ci
from vbcli.errors import SchemaVersionError, ScoreError, UsageError, described
from vbcli.fsio import read_text
from vbcli.progress import Progress

LOG = logging.getLogger("vbcli.asr.evaluate")

SCHEMA_NAME = "vbeam.score"
SCHEMA_VERSION = "1.1"  # 1.1: optional references.speakers (--speaker)


@dataclass(frozen=True)
class Evaluation:
    score: Score
    ci: Interval
    segmentation: str  # "segments", "energy" or "none" (hypothesis file)
    reliable: bool
    collar_s: float
    missing_hypotheses: tuple[str, ...] = ()


def evaluate(
    refs: list[Utterance],
    spec: DecoderSpec,
    source: AudioSource | None = None,
    collar_s: float = 0.1,
    jobs: int = 1,
    normalisation: Normalisation | None = None,
    resamples: int = 1000,
    seed: int = 0,
    progress: Progress | None = None,
    left_out: Sequence[Utterance] = (),
) -> Evaluation:
    """Decode and score ``source`` against ``refs`` (or score the hypotheses of a decoder that needs
    no audio, ``hyp``, ignoring those of the ``left_out`` references)."""
    info = check_decoder(spec)
    missing: list[str] = []
    if not info.needs_audio:
        given = load_hypotheses(spec)
        hyps, missing = match_hypotheses(refs, given.hypotheses(), given.where, left_out)
        segmentation, reliable = "none", True
        if missing:
            LOG.warning("%d reference utterance(s) have no hypothesis in %s, scored as empty: %s",
                        len(missing), given.where, ", ".join(missing[:10]))
    else:
        if source is None:
            raise UsageError(f"the {spec.name} decoder needs audio to decode")
        timed = all(u.start_s is not None for u in refs)
        if timed:
            cuts = cut_by_segments(refs, source.rate, source.samples, collar_s, source.name)
            segmentation, reliable = "segments", True
        else:
            LOG.warning("no segments: cutting %s by energy and matching %d references in order (less reliable)",
                        source.name, len(refs))
            cuts = cut_by_energy(source, refs, collar_s)
            segmentation, reliable = "energy", False
            refs = [
                Utterance(u.id, u.spk, u.text, c.start / source.rate, c.stop / source.rate, u.rec)
                for u, c in zip(refs, cuts, strict=True)
            ]
        hyps = decode_cuts(spec, source, cuts, jobs, progress)
    norm = normalisation or Normalisation()
    score = score_utterances(refs, hyps, norm)
    errors = np.array([u.errors for u in score.utterances])
    n = np.array([u.n for u in score.utterances])
    ci = bootstrap_ci(errors, n, resamples=resamples, seed=seed)
    return Evaluation(score, ci, segmentation, reliable, collar_s, tuple(missing))


def _utt_dict(u: UttScore, details: bool) -> dict[str, Any]:
    out: dict[str, Any] = {
        "id": u.id, "spk": u.spk, "ref": u.ref, "hyp": u.hyp, "n": u.n, "cor": u.cor,
        "sub": u.sub, "del": u.dels, "ins": u.ins, "errors": u.errors,
        "start_s": u.start_s, "end_s": u.end_s,
    }
    if details:
        out["alignment"] = [list(step) for step in u.alignment]
    return out


def score_document(
    ev: Evaluation,
    system: str,
    decoder: DecoderSpec,
    normalisation: Normalisation,
    condition: str = "",
    audio: dict[str, Any] | None = None,
    references: dict[str, Any] | None = None,
    details: bool = False,
) -> dict[str, Any]:
    """The ``vbeam.score`` JSON document (docs/scoring.md)."""
    t = ev.score.totals
    return {
        "schema": SCHEMA_NAME,
        "version": SCHEMA_VERSION,
        "vbeam_version": __version__,
        "system": system,
        "condition": condition,
        "decoder": decoder.describe(),
        "normalisation": normalisation.describe(),
        "audio": audio or {},
        "references": references or {},
        "segmentation": ev.segmentation,
        "collar_s": ev.collar_s,
        "reliable": ev.reliable,
        "totals": {
            "utterances": t.utterances, "words": t.n, "cor": t.cor, "sub": t.sub, "del": t.dels,
            "ins": t.ins, "errors": t.errors, "wer_percent": t.wer_percent,
            "empty_references": t.empty_references, "empty_hypotheses": t.empty_hypotheses,
            "missing_hypotheses": len(ev.missing_hypotheses),
        },
        "ci": {"level": ev.ci.level, "low_percent": ev.ci.low, "high_percent": ev.ci.high,
               "method": "percentile bootstrap over utterances", "resamples": ev.ci.resamples, "seed": ev.ci.seed},
        "speakers": [
            {"spk": spk, "utterances": c.utterances, "words": c.n, "sub": c.sub, "del": c.dels, "ins": c.ins,
             "errors": c.errors, "wer_percent": c.wer_percent}
            for spk, c in ev.score.speakers.items()
        ],
        "utterances": [_utt_dict(u, details) for u in ev.score.utterances],
    }


@dataclass(frozen=True)
class ScoreFile:
    """A score document read back, with the arrays the statistics need."""

    path: str
    system: str
    condition: str
    wer_percent: float
    ids: tuple[str, ...]
    errors: np.ndarray
    n: np.ndarray
    ci_low: float
    ci_high: float
    reliable: bool
    data: dict[str, Any] = field(default_factory=dict, repr=False)


def read_score(path: str | os.PathLike[str]) -> ScoreFile:
    """Read and check a ``vbeam.score`` JSON file."""
    where = str(path)
    made = "make one with: vbeam score TAKE --beam NAME (or --decoder hyp --hyp FILE for a hypothesis file)"
    try:
        text = read_text(path, "a vbeam score file (JSON)", ScoreError)
    except FileNotFoundError as exc:
        raise ScoreError(f"{where}: score file not found") from exc
    except OSError as exc:
        raise ScoreError(f"{where}: cannot read the score file: {exc.strerror or exc}") from exc
    if not text.strip():
        raise ScoreError(f"{where}: empty file, expected a vbeam score file (JSON)", hint=made)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ScoreError(f"{where}: not a vbeam score file (not JSON: {exc.msg} at line {exc.lineno})",
                         hint=made) from exc
    if not isinstance(data, dict) or data.get("schema") != SCHEMA_NAME:
        raise ScoreError(f"{where}: not a vbeam score file (schema {SCHEMA_NAME!r} expected)",
                         hint="make one with: vbeam score TAKE --beam NAME")
    version = str(data.get("version", ""))
    if version.split(".")[0] != SCHEMA_VERSION.split(".")[0]:
        raise SchemaVersionError(f"{where}: score schema {version} is not {SCHEMA_VERSION.split('.')[0]}.x, "
                                 f"which this vbeam {__version__} reads")
    try:
        utts = _typed(data["utterances"], list, "utterances")
        rows = [_typed(u, dict, f"utterances[{i}]") for i, u in enumerate(utts)]
        ids = tuple(_typed(u["id"], str, f"utterances[{i}].id") for i, u in enumerate(rows))
        errors = np.array([_count(u["errors"], f"utterances[{i}].errors") for i, u in enumerate(rows)], dtype=np.int64)
        n = np.array([_count(u["n"], f"utterances[{i}].n") for i, u in enumerate(rows)], dtype=np.int64)
        twice = sorted({u for u in ids if ids.count(u) > 1})
        if twice:
            raise ValueError(f"utterance id {twice[0]!r} appears twice")
        totals = _typed(data["totals"], dict, "totals")
        wer = _number(totals["wer_percent"], "totals.wer_percent")
        if n.sum() and abs(wer - 100.0 * errors.sum() / n.sum()) > 1e-6 * max(1.0, wer):
            raise ValueError(f"totals.wer_percent {wer:g} is not the utterances' 100 errors / words = "
                             f"{100.0 * errors.sum() / n.sum():g}")
        ci = _typed(data.get("ci", {}), dict, "ci")
        return ScoreFile(
            where, _typed(data["system"], str, "system"), _typed(data.get("condition", ""), str, "condition"), wer,
            ids, errors, n, _number(ci.get("low_percent", math.nan), "ci.low_percent", nan=True),
            _number(ci.get("high_percent", math.nan), "ci.high_percent", nan=True),
            _typed(data.get("reliable", True), bool, "reliable"), data,
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise ScoreError(f"{where}: score file lacks or mangles a field: {described(exc)}") from exc


def _typed(value: Any, kind: type, what: str) -> Any:
    if not isinstance(value, kind) or (kind is not bool and isinstance(value, bool)):
        raise TypeError(f"{what} is {value!r}, expected {_KINDS[kind]}")
    return value


_KINDS = {list: "a list", dict: "an object", str: "a string", bool: "true or false"}


def _count(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 1 << 62:
        raise ValueError(f"{what} is {value!r}, expected a count (an integer >= 0)")
    return value


def _number(value: Any, what: str, nan: bool = False) -> float:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not ok or not (math.isfinite(value) or (nan and math.isnan(value))) or value < 0:
        raise ValueError(f"{what} is {value!r}, expected a number >= 0")
    return float(value)


def format_score(doc: dict[str, Any]) -> str:
    """A score document as text: totals with the CI, then the per-speaker table."""
    t = doc["totals"]
    ci = doc["ci"]
    lines = [
        f"system {doc['system']}  decoder {doc['decoder']['name']}  segmentation {doc['segmentation']}"
        + ("" if doc["reliable"] else "  (UNRELIABLE: no segments, energy segmentation)"),
        f"WER {t['wer_percent']:.2f} %  (95 % CI {ci['low_percent']:.2f} - {ci['high_percent']:.2f} %)  "
        f"N {t['words']} words  S {t['sub']}  D {t['del']}  I {t['ins']}  "
        f"utterances {t['utterances']}  empty references {t['empty_references']}  "
        f"empty hypotheses {t['empty_hypotheses']}"
        + (f" ({t['missing_hypotheses']} missing from the hypothesis file)" if t.get("missing_hypotheses") else ""),
        "",
        f"{'speaker':<16} {'utts':>5} {'words':>6} {'sub':>5} {'del':>5} {'ins':>5} {'WER %':>7}",
    ]
    for s in doc["speakers"]:
        lines.append(f"{s['spk']:<16} {s['utterances']:>5} {s['words']:>6} {s['sub']:>5} {s['del']:>5} "
                     f"{s['ins']:>5} {s['wer_percent']:7.2f}")
    return "\n".join(lines) + "\n"
