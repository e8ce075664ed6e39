"""Adapt a PocketSphinx acoustic model to training takes with SphinxTrain (``vbeam adapt``).

The paper's recogniser was trained on environment-matched data (EbT,
docs/testbed.md); vbeam's counterpart adapts the bundled en-us model to
takes rendered by ``vbeam simulate --train`` (or any takes with timed
references), on one channel of their array audio, so that every
beamformer is decoded with the same model.  Methods (``METHODS``):

* ``map``: maximum a posteriori re-estimation of means, variances, mixture
  weights and transition matrices (SphinxTrain ``map_adapt``, its Bayesian
  mean update unless a fixed prior weight ``tau`` is given);
* ``mllr``: one global MLLR transform of the means (``mllr_solve``, applied
  by ``mllr_transform``), everything else kept.

Stages, each with its outputs in ``MODEL_DIR/work`` and a stamp
``work/stamps/<stage>.json`` (a digest of its inputs, the SHA-256 of every
output, its CPU time): a rerun skips a stage whose stamp matches its inputs
and whose outputs still hash as stamped, so an interrupted run resumes.

1. ``base``: the base model's text model definition
   (``pocketsphinx_mdef_convert -text``) and its mixture weights in
   SphinxTrain's format, recovered from the quantised ``sendump``
   (``vbcli.asr.s3io``: each byte at the centre of its quantisation interval,
   renormalised; ``mk_s2sendump`` turns them back into the same bytes).
2. ``data``: every utterance of the takes (segments widened by ``collar_s``)
   cut from channel ``channel`` as 16 kHz PCM-16, with its transcript
   (lower case, between ``<s>`` and ``</s>``); utterances with words the
   dictionary lacks are dropped and listed.
3. ``features``: ``sphinx_fe`` with the base model's ``feat.params`` and
   ``-remove_silence no`` (PocketSphinx 5 decodes every frame).
4. ``bw``: Baum-Welch statistics of the base model on the features
   (``-npart``/``-part``: ``jobs`` processes).
5. ``map`` or ``mllr``: the adapted parameters; for MAP the mixture weights
   are quantised back into a ``sendump`` (``mk_s2sendump -pocketsphinx yes``).

The floor of the mixture weights is the base model's own (``MIXW_FLOOR``):
SphinxTrain's default of 1e-5 would raise every smaller weight of the
bundled model, also of senones the data never saw.

``MODEL_DIR`` then holds a complete PocketSphinx model (``MODEL_FILES``)
and ``manifest.json`` (schema ``vbeam.adapted-model``, ``MANIFEST_SCHEMA``):
the takes, utterances, speakers, sentence ids and seeds trained on, the
parameters, the tools and their package versions, the CPU time per stage,
and the SHA-256 of the base and the adapted files.  ``model_summary``
gives the part of it a score file records (``vbeam score --hmm``).

Every external program runs through ``run_tool``: its output goes to a log
under ``work/logs``; a failure is a ``ToolError`` quoting the log's last
lines, a missing program a ``MissingToolError`` naming its Debian package.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import fcntl
import functools
import hashlib
import json
import logging
import os
import re
import resource
import shutil
import subprocess
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import soundfile as sf

from vbcli import __version__
from vbcli.asr import s3io
from vbcli.asr.models import MANIFEST, MANIFEST_SCHEMA, METHODS, model_summary  # noqa: F401
from vbcli.asr.refs import build_references
from vbcli.asr.segment import DECODER_RATE_HZ, AudioSource, cut_by_segments
from vbcli.errors import (
    DecoderError,
    MissingToolError,
    OutputExistsError,
    TakeError,
    ToolError,
    UsageError,
)
from vbcli.fsio import sha256_file, write_bytes, write_text
from vbcli.sim.scene import TRAIN_SCENE_SCHEMA
from vbcli.take import Take
from vbcli.takecheck import read_kaldi_map, read_segments

LOG = logging.getLogger("vbcli.asr.adapt")

MIXW_FLOOR = 1e-7  # the bundled en-us sendump's largest byte, 158, stands for weights of 1e-7
MODEL_FILES = ("mdef", "means", "variances", "transition_matrices", "sendump", "feat.params", "noisedict")
MANIFEST_VERSION = "1.0"
WORK = "work"
LOG_TAIL_LINES = 6

# program -> Debian package that installs it
TOOL_PACKAGES = {
    "bw": "sphinxtrain",
    "map_adapt": "sphinxtrain",
    "mllr_solve": "sphinxtrain",
    "mllr_transform": "sphinxtrain",
    "mk_s2sendump": "sphinxtrain",
    "sphinx_fe": "sphinxbase-utils",
    "pocketsphinx_mdef_convert": "pocketsphinx",
}
SPHINXTRAIN_DIRS = ("/usr/lib/sphinxtrain", "/usr/local/lib/sphinxtrain", "/usr/libexec/sphinxtrain")

StageProgress = Callable[[str, float, float], None]  # stage, done, total


# --------------------------------------------------------------------------- external programs


def find_tool(name: str) -> str:
    """The path of ``name``: on PATH, else in SphinxTrain's library directory."""
    found = shutil.which(name)
    if found:
        return found
    for d in SPHINXTRAIN_DIRS:
        candidate = Path(d) / name
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return str(candidate)
    package = TOOL_PACKAGES.get(name, "sphinxtrain")
    raise MissingToolError(
        f"{name} is not installed (vbeam adapt runs it)",
        hint=f"install the Debian package {package} (apt-get install {package}; `make install` as root does)",
    )


def tools_available() -> str | None:
    """None when every program adaptation needs is installed, else what is missing (for tests and checks)."""
    missing = []
    for name in TOOL_PACKAGES:
        try:
            find_tool(name)
        except MissingToolError:
            missing.append(f"{name} ({TOOL_PACKAGES[name]})")
    return ", ".join(missing) or None


def _log_tail(text: str) -> str:
    lines = [ln.rstrip() for ln in text.splitlines() if ln.strip() and not ln.startswith("$ ")]
    errors = [ln for ln in lines if re.match(r"\s*(ERROR|FATAL|SYSTEM_ERROR)", ln)]
    tail = errors[-3:] + [ln for ln in lines[-LOG_TAIL_LINES:] if ln not in errors[-3:]]
    return "\n  ".join(tail) if tail else "(no output)"


def run_tool(name: str, args: Sequence[str], log: Path, on_line: Callable[[str], None] | None = None,
             expect: Sequence[Path] = ()) -> None:
    """Run ``name args...`` with its stdout and stderr in ``log``; ``on_line`` sees each output line.

    A non-zero exit, or a missing file of ``expect`` afterwards, is a ``ToolError`` with the log's
    last lines (its ERROR/FATAL lines first).
    """
    exe = find_tool(name)
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w", encoding="utf-8") as handle:
        handle.write("$ " + " ".join([exe, *args]) + "\n")
        try:
            proc = subprocess.Popen([exe, *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                    errors="replace")
        except OSError as exc:
            raise ToolError(f"{name} ({exe}) could not be started: {exc}") from exc
        assert proc.stdout is not None
        for line in proc.stdout:
            handle.write(line)
            if on_line is not None:
                on_line(line)
        code = proc.wait()
    missing = [str(p) for p in expect if not Path(p).is_file()]
    if code != 0 or missing:
        why = f"exit status {code}" if code != 0 else f"no {', '.join(missing)}"
        raise ToolError(f"{name} failed ({why}); the end of its log {log}:\n  {_log_tail(log.read_text('utf-8'))}",
                        hint="the log holds the whole command line and output")


def package_version(package: str) -> str | None:
    """The installed Debian package's version (``dpkg-query``), or None where unknown."""
    exe = shutil.which("dpkg-query")
    if exe is None:
        return None
    proc = subprocess.run([exe, "-W", "-f=${Version}", package], capture_output=True, text=True, check=False)
    return (proc.stdout.strip() or None) if proc.returncode == 0 else None


def tool_versions(names: Sequence[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in names:
        package = TOOL_PACKAGES[name]
        entry = out.setdefault(package, {"package_version": package_version(package), "programs": {}})
        path = find_tool(name)
        entry["programs"][name] = {"path": path, "sha256": sha256_file(path)}
    try:
        import pocketsphinx

        out["pocketsphinx (python)"] = {"version": getattr(pocketsphinx, "__version__", None) or _dist_version()}
    except ImportError:
        pass
    return out


def _dist_version() -> str | None:
    from importlib import metadata

    try:
        return metadata.version("pocketsphinx")
    except metadata.PackageNotFoundError:
        return None


# --------------------------------------------------------------------------- stages and stamps


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode("utf-8")).hexdigest()


def _cpu_s() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


@dataclass
class Stamp:
    stage: str
    key: str
    outputs: dict[str, str]  # path relative to work -> sha256
    cpu_s: float
    wall_s: float
    info: dict[str, Any] = field(default_factory=dict)
    reused: bool = False

    @property
    def digest(self) -> str:
        return _digest(self.outputs)


class WorkDir:
    """``MODEL_DIR/work``: stage outputs and their stamps."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.stamps = root / "stamps"
        self.logs = root / "logs"

    def path(self, rel: str) -> Path:
        return self.root / rel

    def _stamp_path(self, stage: str) -> Path:
        return self.stamps / f"{stage}.json"

    def _intact(self, outputs: dict[str, str]) -> bool:
        for rel, digest in outputs.items():
            p = self.root / rel
            if not p.is_file() or sha256_file(p) != digest:
                LOG.info("%s changed or is missing: its stage is redone", p)
                return False
        return True

    def stage(self, name: str, inputs: dict[str, Any],
              action: Callable[[], tuple[list[Path], dict[str, Any]]]) -> Stamp:
        """Run ``action`` (returning its output files and extra information) unless its stamp holds."""
        key = _digest(inputs)
        path = self._stamp_path(name)
        if path.is_file():
            try:
                old = json.loads(path.read_text(encoding="utf-8"))
                if old.get("key") == key and self._intact(old["outputs"]):
                    LOG.info("%s: done before (stamp %s), skipped", name, path)
                    return Stamp(name, key, old["outputs"], float(old["cpu_s"]), float(old["wall_s"]),
                                 old.get("info", {}), reused=True)
            except (OSError, ValueError, KeyError, TypeError):
                LOG.info("%s: unreadable stamp, the stage is redone", path)
            path.unlink()
        LOG.info("%s: running", name)
        c0, t0 = _cpu_s(), time.perf_counter()
        files, info = action()
        stamp = Stamp(name, key, {str(p.relative_to(self.root)): sha256_file(p) for p in files},
                      _cpu_s() - c0, time.perf_counter() - t0, info)
        doc = {"stage": name, "key": key, "inputs": inputs, "outputs": stamp.outputs, "cpu_s": round(stamp.cpu_s, 3),
               "wall_s": round(stamp.wall_s, 3), "info": info, "vbeam_version": __version__,
               "time": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
        write_text(path, json.dumps(doc, indent=1) + "\n", overwrite=True)
        LOG.info("%s: done in %.1f s CPU", name, stamp.cpu_s)
        return stamp

    @contextlib.contextmanager
    def locked(self) -> Iterator[None]:
        self.root.mkdir(parents=True, exist_ok=True)
        with open(self.root / ".lock", "a+") as lock:
            try:
                fcntl.flock(lock.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError as exc:
                raise UsageError(f"{self.root.parent}: another vbeam adapt is working in this directory",
                                 hint="wait for it to finish, or choose another -o MODEL_DIR") from exc
            try:
                yield
            finally:
                fcntl.flock(lock.fileno(), fcntl.LOCK_UN)


# --------------------------------------------------------------------------- the request


@dataclass(frozen=True)
class AdaptRequest:
    takes: tuple[Path, ...]
    output: Path
    method: str = "map"
    channel: int = 1  # 1-based channel of the takes' audio.wav
    collar_s: float = 0.2
    exclude_speakers: tuple[str, ...] = ()
    hmm: Path | None = None  # base model directory (default: PocketSphinx's bundled en-us)
    dictionary: Path | None = None  # default: the bundled CMUdict
    tau: float | None = None  # MAP: a fixed prior weight (None: map_adapt's Bayesian mean update)
    jobs: int = 1
    overwrite: bool = False

    def parameters(self) -> dict[str, Any]:
        return {"method": self.method, "channel": self.channel, "collar_s": self.collar_s,
                "exclude_speakers": sorted(self.exclude_speakers), "tau": self.tau, "mixw_floor": MIXW_FLOOR}


@dataclass(frozen=True)
class AdaptResult:
    output: Path
    method: str
    utterances: int
    audio_s: float
    dropped: int
    cpu_s: dict[str, float]  # per stage (this run's, or the stamped one for skipped stages)
    reused: tuple[str, ...]  # stages skipped because their stamps held

    @property
    def adaptation_cpu_s(self) -> float:
        """CPU time of the stages that scale with the audio: features, statistics, re-estimation."""
        return sum(v for k, v in self.cpu_s.items() if k in ("features", "bw", *METHODS))


@dataclass(frozen=True)
class BaseModel:
    hmm: Path
    dictionary: Path
    mixw_file: str  # "sendump" or "mixture_weights"
    feat: dict[str, str]  # feat.params
    files: dict[str, str]  # name -> sha256

    @property
    def filler_dict(self) -> Path:
        return self.hmm / "noisedict"


def read_feat_params(path: Path) -> dict[str, str]:
    out: dict[str, str] = {}
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith("-"):
            out[parts[0][1:]] = parts[1]
    return out


def resolve_base(hmm: Path | None, dictionary: Path | None) -> BaseModel:
    from vbcli.asr.decoders import DecoderSpec, pocketsphinx_paths

    paths = pocketsphinx_paths(DecoderSpec(hmm=str(hmm) if hmm else None,
                                           dictionary=str(dictionary) if dictionary else None))
    root = Path(str(paths["hmm"]))
    dict_path = Path(str(paths["dict"]))
    if not root.is_dir():
        raise UsageError(f"--hmm {root}: not a directory", hint="give a PocketSphinx acoustic model directory")
    mixw = "sendump" if (root / "sendump").is_file() else "mixture_weights"
    need = ["mdef", "means", "variances", "transition_matrices", mixw, "feat.params", "noisedict"]
    missing = [n for n in need if not (root / n).is_file()]
    if missing:
        raise DecoderError(f"{root}: the base model lacks {', '.join(missing)}",
                           hint="adaptation needs a complete PocketSphinx model (mdef, means, variances, "
                                "transition_matrices, sendump or mixture_weights, feat.params, noisedict)")
    if not dict_path.is_file():
        raise UsageError(f"--dict {dict_path}: no such dictionary file")
    feat = read_feat_params(root / "feat.params")
    if "lda" in feat:
        raise DecoderError(f"{root}: a model with an LDA/MLLT transform (feat.params -lda) is not supported")
    files = {n: sha256_file(root / n) for n in need}
    return BaseModel(root, dict_path, mixw, feat, files)


# --------------------------------------------------------------------------- the stages


def _base_stage(work: WorkDir, base: BaseModel) -> Stamp:
    def action() -> tuple[list[Path], dict[str, Any]]:
        mdef_txt = work.path("base/mdef.txt")
        mdef_txt.parent.mkdir(parents=True, exist_ok=True)
        run_tool("pocketsphinx_mdef_convert", ["-text", str(base.hmm / "mdef"), str(mdef_txt)],
                 work.logs / "mdef_convert.log", expect=[mdef_txt])
        mdef = s3io.read_text_mdef(mdef_txt)
        mixw_out = work.path("base/mixture_weights")
        if base.mixw_file == "sendump":
            dump = s3io.read_sendump(base.hmm / "sendump")
            if dump.n_senones != mdef.n_tied_states:
                raise DecoderError(f"{base.hmm}: sendump has {dump.n_senones} senones, mdef {mdef.n_tied_states}")
            s3io.write_mixw(mixw_out, dump.mixw(renormalise=True).astype(np.float32), overwrite=True)
        else:
            write_bytes(mixw_out, (base.hmm / "mixture_weights").read_bytes(), overwrite=True)
        means = s3io.read_gaussians(base.hmm / "means")
        n_cb = means[0].shape[0]
        kind = base.feat.get("model") or ("semi" if n_cb == 1 else "ptm" if n_cb == len(mdef.ciphones) else "cont")
        return [mdef_txt, mixw_out], {"model_type": kind, "codebooks": n_cb, "senones": mdef.n_tied_states,
                                      "ciphones": list(mdef.ciphones)}

    return work.stage("base", {"base": base.files, "tool": "pocketsphinx_mdef_convert"}, action)


def _dictionary_words(path: Path) -> set[str]:
    """The words with a main entry (``word(2)`` alternates alone do not do for bw)."""
    return {parts[0] for parts in (line.split() for line in path.read_text(encoding="utf-8", errors="replace")
                                   .splitlines()) if parts and not re.search(r"\(\d+\)$", parts[0])}


@dataclass(frozen=True)
class SceneInfo:
    """What a simulated take's ``truth/scene.json`` says about its speech."""

    summary: dict[str, Any]  # schema, seed, sentence split... (recorded in the manifest)
    rows: dict[str, dict[str, Any]]  # utterance id -> {"sentence": id, "noisy": bool or None}


@dataclass(frozen=True)
class TakeInput:
    path: Path
    audio: Path
    audio_sha256: str
    refs: dict[str, Path]
    scene: SceneInfo | None


_TRAIN_KEYS = ("seed", "sentence_split", "sentence_pool_sha256", "speech", "voices", "clean_share", "snr_range_db",
               "angles_deg", "distances_m", "rt60_s")


def read_scene(path: Path) -> SceneInfo | None:
    """The speech of a take's ``truth/scene.json``: a training scene (``vbeam simulate --train``) or
    a test scene (``vbeam simulate``); None for anything else."""
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise TakeError(f"{path}: not readable JSON: {exc}") from exc
    if not isinstance(doc, dict):
        return None
    if doc.get("schema") == TRAIN_SCENE_SCHEMA:
        rows = {r["utt"]: {"sentence": r.get("sentence"), "noisy": r.get("noisy")}
                for r in doc.get("utterances", []) if isinstance(r, dict) and "utt" in r}
        return SceneInfo({"schema": TRAIN_SCENE_SCHEMA, **{k: doc.get(k) for k in _TRAIN_KEYS}}, rows)
    if doc.get("schema") == "vbeam.scene":
        material = doc["sentences"] if isinstance(doc.get("sentences"), dict) else {}
        rows = {r["utt"]: {"sentence": r.get("sentence"), "noisy": None}
                for r in material.get("utterances", []) if isinstance(r, dict) and "utt" in r}
        return SceneInfo({"schema": "vbeam.scene", "seed": doc.get("seed"), "condition": doc.get("condition"),
                          "sentence_split": material.get("split"), "sentence_pool_sha256": material.get("sha256"),
                          "speech": doc.get("speech")}, rows)
    return None


def warn_test_sentences(takes: Sequence[TakeInput]) -> list[str]:
    """Warn about takes read from the test sentences (a model adapted on them has heard the test
    sentences); returns their paths."""
    bad = [str(t.path) for t in takes if t.scene is not None and t.scene.summary.get("sentence_split") == "test"]
    if bad:
        LOG.warning("%s: simulated from the test sentences; do not score the adapted model on takes of the test "
                    "split (make training takes with vbeam simulate --train)", ", ".join(bad))
    return bad


def _take_input(path: Path) -> TakeInput:
    take = Take.open(path)
    audio = take.require("audio", "adaptation needs the take's array audio (vbeam simulate --train, or vbeam extract)")
    refs = take.require("references", "adaptation needs the take's refs/ (text and segments)")
    if refs.segments is None:
        raise TakeError(f"{path}: the take's references have no segments",
                        hint="adaptation cuts utterances by their segments (refs/segments)")
    files = {"text": take.file(refs.text.path), "segments": take.file(refs.segments.path)}
    if refs.utt2spk is not None:
        files["utt2spk"] = take.file(refs.utt2spk.path)
    truth = take.manifest.streams.truth
    scene = read_scene(take.file(truth.scene.path)) if truth is not None and truth.scene is not None else None
    audio_path = take.file(audio.file.path)
    return TakeInput(path, audio_path, sha256_file(audio_path), files, scene)


def _data_stage(work: WorkDir, req: AdaptRequest, takes: list[TakeInput], base: BaseModel,
                progress: StageProgress | None) -> Stamp:
    inputs = {
        "takes": [{"path": str(t.path.resolve()), "audio_sha256": t.audio_sha256,
                   "refs": {k: sha256_file(v) for k, v in t.refs.items()}} for t in takes],
        "channel": req.channel, "collar_s": req.collar_s, "exclude_speakers": sorted(req.exclude_speakers),
        "dictionary": sha256_file(base.dictionary),
    }

    def action() -> tuple[list[Path], dict[str, Any]]:
        vocabulary = _dictionary_words(base.dictionary)
        wav_root = work.path("wav")
        if wav_root.exists():
            shutil.rmtree(wav_root)
        files: list[Path] = []
        fileids: list[str] = []
        transcripts: list[str] = []
        utts: list[dict[str, Any]] = []
        dropped: list[dict[str, Any]] = []
        excluded = set(req.exclude_speakers)
        plan = []
        for ti, t in enumerate(takes):
            source = AudioSource(t.audio, req.channel - 1)
            text = read_kaldi_map(t.refs["text"])
            segs = read_segments(t.refs["segments"])
            spk = read_kaldi_map(t.refs["utt2spk"]) if "utt2spk" in t.refs else None
            refs = build_references(text, segs, spk, str(t.refs["text"]))
            cuts = cut_by_segments(refs, source.rate, source.samples, req.collar_s, source.name)
            plan.append((ti, t, source, refs, cuts))
        total = sum(len(p[3]) for p in plan)
        done = 0
        for ti, t, source, refs, cuts in plan:
            rows = t.scene.rows if t.scene is not None else {}
            for u, c in zip(refs, cuts, strict=True):
                done += 1
                if progress:
                    progress("cut", done, total)
                words = u.text.lower().split()
                where = {"take": str(t.path), "utt": u.id, "speaker": u.spk}
                if u.spk in excluded:
                    continue
                oov = sorted({w for w in words if w not in vocabulary})
                if not words or oov:
                    dropped.append({**where, "reason": f"not in the dictionary: {' '.join(oov)}" if oov
                                    else "empty transcript"})
                    continue
                fid = f"{ti:03d}/{u.id}"
                wav = wav_root / f"{fid}.wav"
                wav.parent.mkdir(parents=True, exist_ok=True)
                pcm = source.pcm16(c)
                sf.write(str(wav), pcm, DECODER_RATE_HZ, subtype="PCM_16")
                files.append(wav)
                fileids.append(fid)
                transcripts.append(f"<s> {' '.join(words)} </s> ({u.id})")
                row = rows.get(u.id, {})
                utts.append({**where, "fileid": fid, "seconds": round(len(pcm) / DECODER_RATE_HZ, 3),
                             "sentence": row.get("sentence"), "noisy": row.get("noisy")})
        if not fileids:
            raise UsageError(f"no usable training utterances in {', '.join(str(t.path) for t in takes)} "
                             f"({len(dropped)} dropped, speakers excluded: {', '.join(sorted(excluded)) or 'none'})",
                             hint="give takes with timed references (refs/segments) in the dictionary's words")
        if dropped:
            LOG.warning("%d utterance(s) dropped (words not in the dictionary or empty), e.g. %s: %s",
                        len(dropped), dropped[0]["utt"], dropped[0]["reason"])
        data = work.path("data")
        write_text(data / "fileids", "".join(f + "\n" for f in fileids), overwrite=True)
        write_text(data / "transcription", "".join(t + "\n" for t in transcripts), overwrite=True)
        write_text(data / "utterances.json", json.dumps({"utterances": utts, "dropped": dropped}, indent=1) + "\n",
                   overwrite=True)
        return [data / "fileids", data / "transcription", data / "utterances.json", *files], {
            "utterances": len(fileids), "dropped": len(dropped),
            "audio_s": round(sum(u["seconds"] for u in utts), 3)}

    return work.stage("data", inputs, action)


def _split(items: list[str], parts: int) -> list[list[str]]:
    bounds = np.linspace(0, len(items), parts + 1).round().astype(int)
    return [items[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]


class _Counter:
    """Counts progress lines from parallel tools."""

    def __init__(self, stage: str, total: int, pattern: str, progress: StageProgress | None) -> None:
        self.stage, self.total, self.pattern, self.progress = stage, total, pattern, progress
        self.done = 0
        self._lock = threading.Lock()

    def __call__(self, line: str) -> None:
        if self.pattern in line:
            with self._lock:
                self.done += 1
                if self.progress:
                    self.progress(self.stage, min(self.done, self.total), self.total)


def _parallel(calls: list[Callable[[], None]]) -> None:
    if len(calls) == 1:
        calls[0]()
        return
    with ThreadPoolExecutor(max_workers=len(calls)) as pool:
        for fut in [pool.submit(c) for c in calls]:
            fut.result()


def _features_stage(work: WorkDir, req: AdaptRequest, base: BaseModel, data: Stamp,
                    progress: StageProgress | None) -> Stamp:
    inputs = {"data": data.digest, "feat.params": base.files["feat.params"], "tool": "sphinx_fe"}

    def action() -> tuple[list[Path], dict[str, Any]]:
        fileids = work.path("data/fileids").read_text(encoding="utf-8").split()
        mfc = work.path("mfc")
        if mfc.exists():
            shutil.rmtree(mfc)
        for fid in fileids:
            (mfc / fid).parent.mkdir(parents=True, exist_ok=True)
        count = _Counter("features", len(fileids), "Converting", progress)
        calls: list[Callable[[], None]] = []
        for k, part in enumerate(_split(fileids, max(1, req.jobs))):
            ctl = work.path(f"features/ctl.{k}")
            write_text(ctl, "".join(f + "\n" for f in part), overwrite=True)
            args = ["-argfile", str(base.hmm / "feat.params"), "-samprate", str(DECODER_RATE_HZ), "-c", str(ctl),
                    "-di", str(work.path("wav")), "-do", str(mfc), "-ei", "wav", "-eo", "mfc", "-mswav", "yes",
                    "-remove_silence", "no"]
            expect = [mfc / f"{f}.mfc" for f in part]
            calls.append(functools.partial(run_tool, "sphinx_fe", args, work.logs / f"sphinx_fe.{k}.log", count,
                                           expect))
        _parallel(calls)
        return [mfc / f"{f}.mfc" for f in fileids], {"files": len(fileids)}

    return work.stage("features", inputs, action)


def _feature_args(base: BaseModel) -> list[str]:
    f = base.feat
    return ["-feat", f.get("feat", "1s_c_d_dd"), *(["-svspec", f["svspec"]] if "svspec" in f else []),
            "-cmn", f.get("cmn", "current"), "-agc", f.get("agc", "none"), "-varnorm", f.get("varnorm", "no")]


def _ts2cb(model_type: str) -> str:
    return {"ptm": ".ptm.", "semi": ".semi.", "cont": ".cont."}.get(model_type, ".cont.")


def _bw_stage(work: WorkDir, req: AdaptRequest, base: BaseModel, base_stamp: Stamp, data: Stamp, feats: Stamp,
              progress: StageProgress | None) -> Stamp:
    parts = max(1, min(req.jobs, int(data.info["utterances"])))
    # the parts (processes) are not an input: their statistics add up to the same sums
    inputs = {"base": base_stamp.digest, "base_files": base.files, "data": data.digest, "features": feats.digest,
              "dictionary": sha256_file(base.dictionary), "tool": "bw"}

    def action() -> tuple[list[Path], dict[str, Any]]:
        accum = work.path("accum")
        if accum.exists():
            shutil.rmtree(accum)
        n = int(data.info["utterances"])
        count = _Counter("statistics", n, "utt>", progress)
        skipped: list[str] = []
        lock = threading.Lock()

        def watch(line: str) -> None:
            count(line)
            m = re.search(r"Skipped utterance '(.*)'", line)
            if m:
                with lock:
                    skipped.append(m.group(1))

        common = ["-moddeffn", str(work.path("base/mdef.txt")), "-ts2cbfn", _ts2cb(base_stamp.info["model_type"]),
                  "-meanfn", str(base.hmm / "means"), "-varfn", str(base.hmm / "variances"),
                  "-tmatfn", str(base.hmm / "transition_matrices"), "-mixwfn", str(work.path("base/mixture_weights")),
                  *_feature_args(base), "-dictfn", str(base.dictionary), "-fdictfn", str(base.filler_dict),
                  "-ctlfn", str(work.path("data/fileids")), "-lsnfn", str(work.path("data/transcription")),
                  "-cepdir", str(work.path("mfc")), "-cepext", "mfc"]
        calls: list[Callable[[], None]] = []
        outputs = []
        for k in range(parts):
            d = accum / str(k)
            d.mkdir(parents=True)
            files = [d / "gauden_counts", d / "mixw_counts", d / "tmat_counts"]
            outputs += files
            args = [*common, "-accumdir", str(d), "-npart", str(parts), "-part", str(k + 1)]
            calls.append(functools.partial(run_tool, "bw", args, work.logs / f"bw.{k}.log", watch, files))
        _parallel(calls)
        if len(skipped) >= n:
            raise ToolError(f"bw could align none of the {n} utterances (see {work.logs}/bw.*.log)",
                            hint="are the transcripts those of the audio? is the channel the right one?")
        if skipped:
            LOG.warning("bw skipped %d of %d utterances (no alignment), e.g. %s", len(skipped), n, skipped[0])
        return outputs, {"parts": parts, "skipped": len(skipped), "skipped_transcripts": skipped[:50]}

    return work.stage("bw", inputs, action)


def _accumdirs(work: WorkDir, parts: int) -> str:
    """The statistics directories as SphinxTrain takes a list: comma-separated."""
    return ",".join(str(work.path(f"accum/{k}")) for k in range(parts))


def _map_stage(work: WorkDir, req: AdaptRequest, base: BaseModel, base_stamp: Stamp, stats: Stamp) -> Stamp:
    inputs = {"bw": stats.digest, "base": base_stamp.digest, "base_files": base.files, "tau": req.tau,
              "mixw_floor": MIXW_FLOOR, "tool": "map_adapt"}

    def action() -> tuple[list[Path], dict[str, Any]]:
        out = work.path("map")
        out.mkdir(parents=True, exist_ok=True)
        files = {n: out / n for n in ("means", "variances", "mixture_weights", "transition_matrices")}
        tau = ["-fixedtau", "yes", "-bayesmean", "no", "-tau", repr(req.tau)] if req.tau is not None else []
        args = ["-moddeffn", str(work.path("base/mdef.txt")), "-ts2cbfn", _ts2cb(base_stamp.info["model_type"]),
                "-meanfn", str(base.hmm / "means"), "-varfn", str(base.hmm / "variances"),
                "-mixwfn", str(work.path("base/mixture_weights")), "-tmatfn", str(base.hmm / "transition_matrices"),
                "-accumdir", _accumdirs(work, int(stats.info["parts"])),
                "-mapmeanfn", str(files["means"]), "-mapvarfn", str(files["variances"]),
                "-mapmixwfn", str(files["mixture_weights"]), "-maptmatfn", str(files["transition_matrices"]),
                "-mwfloor", repr(MIXW_FLOOR), *tau]
        for f in files.values():
            f.unlink(missing_ok=True)
        run_tool("map_adapt", args, work.logs / "map_adapt.log", expect=list(files.values()))
        outputs = list(files.values())
        if base.mixw_file == "sendump":
            dump = out / "sendump"
            dump.unlink(missing_ok=True)
            run_tool("mk_s2sendump", ["-pocketsphinx", "yes", "-moddeffn", str(work.path("base/mdef.txt")),
                                      "-mixwfn", str(files["mixture_weights"]), "-mwfloor", repr(MIXW_FLOOR),
                                      "-sendumpfn", str(dump)], work.logs / "mk_s2sendump.log", expect=[dump])
            outputs.append(dump)
        return outputs, {}

    return work.stage("map", inputs, action)


def _mllr_stage(work: WorkDir, base: BaseModel, stats: Stamp) -> Stamp:
    inputs = {"bw": stats.digest, "base_files": base.files, "tool": "mllr_solve+mllr_transform"}

    def action() -> tuple[list[Path], dict[str, Any]]:
        out = work.path("mllr")
        out.mkdir(parents=True, exist_ok=True)
        matrix, means = out / "mllr_matrix", out / "means"
        for f in (matrix, means):
            f.unlink(missing_ok=True)
        run_tool("mllr_solve", ["-meanfn", str(base.hmm / "means"), "-varfn", str(base.hmm / "variances"),
                                "-outmllrfn", str(matrix), "-accumdir", _accumdirs(work, int(stats.info["parts"]))],
                 work.logs / "mllr_solve.log", expect=[matrix])
        run_tool("mllr_transform", ["-inmeanfn", str(base.hmm / "means"), "-outmeanfn", str(means),
                                    "-mllrmat", str(matrix)], work.logs / "mllr_transform.log", expect=[means])
        return [matrix, means], {}

    return work.stage("mllr", inputs, action)


# --------------------------------------------------------------------------- the model directory


def _check_output(out: Path, overwrite: bool) -> None:
    if out.exists() and not out.is_dir():
        raise UsageError(f"-o {out}: exists and is not a directory", hint="give a directory for the model")
    if not out.is_dir():
        return
    if (out / MANIFEST).is_file():
        if not overwrite:
            raise OutputExistsError(out)
        return
    if (out / WORK / "stamps").is_dir():
        return  # an unfinished run: resumed
    if any(out.iterdir()):
        raise UsageError(f"-o {out}: a directory that vbeam adapt did not make (no manifest.json or work/)",
                         hint="choose a new or empty -o MODEL_DIR; vbeam never deletes files it did not write")


def _model_sources(work: WorkDir, method: str, base: BaseModel) -> dict[str, Path]:
    src = {n: base.hmm / n for n in ("mdef", "means", "variances", "transition_matrices", "feat.params",
                                     "noisedict")}
    if base.mixw_file == "sendump":
        src["sendump"] = base.hmm / "sendump"
    else:
        src["mixture_weights"] = base.hmm / "mixture_weights"
    if method == "map":
        for n in ("means", "variances", "transition_matrices"):
            src[n] = work.path(f"map/{n}")
        src[base.mixw_file] = work.path(f"map/{base.mixw_file}")
    else:
        src["means"] = work.path("mllr/means")
        src["mllr_matrix"] = work.path("mllr/mllr_matrix")
    return src


def _remove_previous_model(out: Path, keep: set[str]) -> None:
    """Unpublish a finished model (its manifest first) and delete the files of it that the new one lacks."""
    path = out / MANIFEST
    if not path.is_file():
        return
    try:
        listed = json.loads(path.read_text(encoding="utf-8")).get("files", {})
    except (OSError, ValueError, AttributeError):
        listed = {}
    path.unlink()
    for name in listed:
        if name not in keep and "/" not in name and (out / name).is_file():
            (out / name).unlink()


def _training_summary(work: WorkDir, takes: list[TakeInput], req: AdaptRequest, stats: Stamp) -> dict[str, Any]:
    doc = json.loads(work.path("data/utterances.json").read_text(encoding="utf-8"))
    utts = doc["utterances"]
    per_take = []
    for ti, t in enumerate(takes):
        mine = [u for u in utts if u["fileid"].startswith(f"{ti:03d}/")]
        per_take.append({
            "path": str(t.path.resolve()), "audio_sha256": t.audio_sha256, "channel": req.channel,
            "utterances": len(mine), "audio_s": round(sum(u["seconds"] for u in mine), 3),
            "scene": t.scene.summary if t.scene is not None else None,
        })
    sentences = sorted({u["sentence"] for u in utts if u.get("sentence")})
    return {
        "takes": per_take, "utterances": len(utts), "audio_s": round(sum(u["seconds"] for u in utts), 3),
        "speakers": dict(sorted(Counter(u["speaker"] for u in utts).items())),
        "excluded_speakers": sorted(req.exclude_speakers),
        "noise_free_utterances": sum(1 for u in utts if u.get("noisy") is False),
        "sentence_ids": sentences, "seeds": sorted({t.scene.summary["seed"] for t in takes
                                                      if t.scene is not None and t.scene.summary.get("seed") is not None}),
        "dropped": doc["dropped"], "not_aligned_by_bw": int(stats.info.get("skipped", 0)),
    }


def adapt(req: AdaptRequest, progress: StageProgress | None = None) -> AdaptResult:
    """Adapt the base model to the takes of ``req`` into ``req.output``; see the module docstring."""
    if req.method not in METHODS:
        raise UsageError(f"unknown adaptation method {req.method!r}", hint=f"use one of {', '.join(METHODS)}")
    if not req.takes:
        raise UsageError("give at least one training take")
    if req.tau is not None and (req.method != "map" or not req.tau > 0):
        raise UsageError("--tau is MAP's prior weight: a positive number, with --method map")
    out = Path(req.output)
    _check_output(out, req.overwrite)
    base = resolve_base(req.hmm, req.dictionary)
    takes = [_take_input(Path(p)) for p in req.takes]
    warn_test_sentences(takes)
    programs = ["pocketsphinx_mdef_convert", "sphinx_fe", "bw",
                *(["map_adapt", "mk_s2sendump"] if req.method == "map" else ["mllr_solve", "mllr_transform"])]
    for name in programs:
        find_tool(name)
    work = WorkDir(out / WORK)
    with work.locked():
        base_stamp = _base_stage(work, base)
        data = _data_stage(work, req, takes, base, progress)
        feats = _features_stage(work, req, base, data, progress)
        stats = _bw_stage(work, req, base, base_stamp, data, feats, progress)
        final = _map_stage(work, req, base, base_stamp, stats) if req.method == "map" else \
            _mllr_stage(work, base, stats)
        stamps = [base_stamp, data, feats, stats, final]
        sources = _model_sources(work, req.method, base)
        _remove_previous_model(out, set(sources))
        files = {}
        for name, src in sources.items():
            write_bytes(out / name, src.read_bytes(), overwrite=True)
            files[name] = sha256_file(out / name)
        cpu = {s.stage: round(s.cpu_s, 3) for s in stamps}
        training = _training_summary(work, takes, req, stats)
        minutes = training["audio_s"] / 60.0
        scaling = sum(cpu[k] for k in ("features", "bw", req.method))
        manifest = {
            "schema": MANIFEST_SCHEMA, "version": MANIFEST_VERSION, "vbeam_version": __version__,
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "method": req.method, "parameters": {**req.parameters(), "model_type": base_stamp.info["model_type"],
                                                 "bw_parts": stats.info["parts"],
                                                 "features": {k: base.feat[k] for k in sorted(base.feat)}},
            "base_model": {"path": str(base.hmm), "files": base.files},
            "dictionary": {"path": str(base.dictionary), "sha256": sha256_file(base.dictionary)},
            "training": training,
            "tools": tool_versions(programs),
            "cpu_s": cpu,
            "cpu_s_per_audio_minute": round(scaling / minutes, 3) if minutes > 0 else None,
            "files": files,
        }
        write_text(out / MANIFEST, json.dumps(manifest, indent=1) + "\n", overwrite=True)
    return AdaptResult(out, req.method, training["utterances"], training["audio_s"], len(training["dropped"]), cpu,
                       tuple(s.stage for s in stamps if s.reused))


