"""Adapted acoustic-model directories (``vbeam adapt -o MODEL_DIR``): their manifest, as a score records it."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from vbcli.errors import DecoderError
from vbcli.fsio import sha256_file

METHODS = ("map", "mllr")
MANIFEST = "manifest.json"
MANIFEST_SCHEMA = "vbeam.adapted-model"


def model_summary(hmm: str | os.PathLike[str]) -> dict[str, Any] | None:
    """What a score file records of an adapted model directory: its manifest's summary with the
    SHA-256 of each model file, and whether the files still hash as the manifest says; None without a
    manifest.  Not the manifest's own hash nor its creation time: they change with every run of
    ``vbeam adapt`` (its CPU times), and the same model must give the same score file."""
    path = Path(hmm) / MANIFEST
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        if doc.get("schema") != MANIFEST_SCHEMA:
            return None
        training = doc["training"]
        files = doc["files"]
        match = all((Path(hmm) / n).is_file() and sha256_file(Path(hmm) / n) == h for n, h in files.items())
        return {
            "manifest": str(path), "method": doc["method"], "files": files, "base_model": doc["base_model"]["path"],
            "takes": [t["path"] for t in training["takes"]], "utterances": training["utterances"],
            "audio_s": training["audio_s"], "speakers": training["speakers"],
            "excluded_speakers": training.get("excluded_speakers", []),
            "sentence_splits": sorted({str((t.get("scene") or {}).get("sentence_split")) for t in training["takes"]}),
            "files_match_manifest": match,
        }
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise DecoderError(f"{path}: not a readable adapted-model manifest: {exc}",
                           hint="re-make the model with vbeam adapt, or remove manifest.json") from exc
