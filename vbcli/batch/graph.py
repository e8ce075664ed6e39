"""The task graphs of ``vbeam batch``: the Makefile's rules as data.

A :class:`Kind` is one rule of the Makefile: the ``vbeam`` command line it runs (a list of
tokens formatted from the step's fields; ``"{name*}"`` expands a list field into many tokens,
an empty token is dropped), where its standard output goes, the paths it reads and writes, and
which entries of its take's manifest it makes.  :data:`KINDS` is the table of them; the builders
(:func:`reproduction`, :func:`archive`) instantiate a :class:`Step` per kind and take with the
dependencies of the Makefile.  Adding a rule to the Makefile means adding a row to :data:`KINDS`
and a few lines to a builder; ``tests/batch/test_graph.py`` checks the graph against
``make -n reproduce`` so the two cannot drift apart silently.

Nothing here imports Dask: ``vbeam batch --dry-run`` and the tests use the graph without it.
"""

from __future__ import annotations

import os
import shlex
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vbcli.errors import UsageError

#: The Makefile's defaults for ``make reproduce`` (its ``?=`` lines; tests/batch/test_graph.py
#: checks that they agree).
REPRODUCE_DEFAULTS: dict[str, Any] = {
    "utts": 60,
    "snrs": (5, 10, 15, 20),
    "conditions": ("NST-1", "NST-2", "VbST-1", "VbST-2"),
    "methods": ("beamformit", "beamformit-aoi", "ds-aoi", "ref", "ds", "mvdr-aoi", "beamformit+pf",
                "beamformit-aoi+pf", "ds-aoi+pf", "mvdr-aoi+pf"),
    "seed": 1,
    "baseline": "beamformit",
    "score_jobs": 1,
    "recogniser": "adapted",
    "train_utts": 800,
    "adapt_jobs": 1,
}
DEVNULL = "/dev/null"
#: What ``vbeam report -o DIR`` writes into DIR (vbcli.asr.report.REPORT_FILES; the test checks it).
REPORT_FILES = ("report.md", "report.csv", "wer.png", "pooled.csv")
#: RECOGNISER of the Makefile: which of the model folder's files every score step reads.
RECOGNISERS = ("adapted", "tasklm", "bundled")
POSTFILTER = "+pf"  # a beam METHOD+pf is vbeam beamform --method METHOD --postfilter


@dataclass(frozen=True)
class Kind:
    """One rule of the Makefile.

    ``argv``, ``stdout``, ``inputs``, ``outputs`` and ``mkdirs`` are templates over the step's
    fields.  ``manifest``: the take's manifest entries the step makes, as ``(stream, key)``
    (``key`` a template or ``None`` for the whole stream); ``made_by``: with ``stream`` ``"*"``,
    every stream the named command made (extract).  A take's ``take.json`` is never an output: every
    step on the take rewrites it, so its hash would make every earlier step look stale.
    """

    name: str
    argv: tuple[str, ...]
    outputs: tuple[str, ...]
    inputs: tuple[str, ...] = ()
    stdout: str | None = None
    mkdirs: tuple[str, ...] = ()
    manifest: tuple[tuple[str, str | None], ...] = ()
    made_by: str | None = None


KINDS: dict[str, Kind] = {k.name: k for k in (
    Kind("images",  # one condition rendered once: every SNR is mixed from it
         ("simulate", "{q}", "--condition", "{cond}", "--utterances", "{utts}", "--seed", "{seed}", "--images",
          "{images}", "--overwrite"),
         outputs=("{images}",), stdout="{root}/images/{cond}.txt", mkdirs=("{root}/images",)),
    Kind("mix",
         ("simulate", "{q}", "--mix-from", "{images}", "--snr", "{snr}", "-o", "{bag}", "--overwrite"),
         inputs=("{images}",), outputs=("{bag}", "{truth}"), stdout="{dir}/bags/{cond}.txt",
         mkdirs=("{dir}/bags",)),
    Kind("train",  # the recogniser's training take (RECOGNISER=adapted)
         ("simulate", "{q}", "--train", "--utterances", "{train_utts}", "--seed", "{train_seed}", "-o", "{train}",
          "--overwrite"),
         outputs=("{train}",), stdout="{model}/train.txt", mkdirs=("{model}",)),
    Kind("adapt",
         ("adapt", "{q}", "{train}", "-o", "{map}", "--jobs", "{adapt_jobs}", "--overwrite"),
         inputs=("{train}",), outputs=("{map}",), stdout="{model}/adapt.txt"),
    Kind("lm",  # the task trigram (RECOGNISER=adapted or tasklm)
         ("lm", "{q}", "-o", "{lm}", "--overwrite"),
         outputs=("{lm}",), stdout="{model}/lm.txt", mkdirs=("{model}",)),
    Kind("extract",
         ("extract", "{q}", "{bag}", "-o", "{take}", "--overwrite"),
         inputs=("{bag}",), outputs=("{take}/audio.wav",), stdout="{dir}/bags/{cond}.extract.txt",
         manifest=(("*", None),), made_by="extract"),
    Kind("extract-bag",  # a lab's own bag, with its references (and optionally ground truth)
         ("extract", "{q}", "{bag}", "--refs", "{refs}", "{truth_opt*}", "-o", "{take}", "--overwrite"),
         inputs=("{bag}", "{refs}"), outputs=("{take}/audio.wav",),
         manifest=(("*", None),), made_by="extract"),
    Kind("track",
         ("track", "{q}", "{take}", "--overwrite"),
         inputs=("{take}/audio.wav",), outputs=("{take}/aoi.csv",), manifest=(("aoi", None),)),
    Kind("beamform",  # {method}: the beam's name, METHOD or METHOD+pf (--postfilter)
         ("beamform", "{q}", "{take}", "--method", "{base}", "{postfilter*}", "--overwrite"),
         inputs=("{take}/audio.wav", "{aoi*}"), outputs=("{take}/beams/{method}.wav",),
         stdout="{dir}/logs/{cond}-beamform-{method}.txt", mkdirs=("{dir}/logs",),
         manifest=(("beams", "{method}"),)),
    Kind("score",
         ("score", "{q}", "{take}", "--beam", "{method}", "{score_opts*}", "--overwrite", "-j", "{score_jobs}"),
         inputs=("{take}/beams/{method}.wav", "{score_deps*}"), outputs=("{take}/scores/{method}.json",),
         stdout="{dir}/logs/{cond}-score-{method}.txt", mkdirs=("{dir}/logs",),
         manifest=(("scores", "{method}"),)),
    Kind("eval",
         ("experiment", "eval", "{take}", "-o", "{out}", "--overwrite"),
         inputs=("{beams*}",), outputs=("{out}",), mkdirs=("{dir}/eval",)),
    Kind("tracking",
         ("experiment", "aoi", "{take}", "-o", "{out}", "--overwrite"),
         inputs=("{take}/aoi.csv",), outputs=("{out}",), mkdirs=("{dir}/tracking",)),
    Kind("report",  # one SNR's takes (or a lab's), or every take of the run (pooled)
         ("report", "{q}", "{takes*}", "--baseline", "{baseline}", "-o", "{out}", "--overwrite"),
         inputs=("{scores*}",), outputs=tuple(f"{{out}}/{name}" for name in REPORT_FILES), stdout=DEVNULL),
    Kind("curves",
         ("experiment", "curves", "{pairs*}", "--baseline", "{baseline}", "-o", "{dir}", "--overwrite"),
         inputs=("{reports*}",), outputs=("{dir}/wer_vs_snr.csv", "{dir}/wer_vs_snr.png")),
    Kind("concat",
         ("experiment", "concat", "{parts*}", "-o", "{out}", "--overwrite"),
         inputs=("{parts*}",), outputs=("{out}",)),
    Kind("summary",
         ("experiment", "summary", "{reports*}", "{curves_opt*}", "{eval_opt*}", "--tracking", "{tracking}",
          "{pooled_opt*}", "--baseline", "{baseline}", "-o", "{out}", "--overwrite"),
         inputs=("{reports*}", "{extra*}", "{tracking}"), outputs=("{out}",)),
)}


@dataclass(frozen=True)
class Step:
    """One task: a ``vbeam`` command line with its files and the steps it waits for."""

    key: str
    kind: str
    argv: tuple[str, ...]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    stdout: str | None = None
    mkdirs: tuple[str, ...] = ()
    deps: tuple[str, ...] = ()
    take: str | None = None
    manifest: tuple[tuple[str, str | None], ...] = ()
    made_by: str | None = None

    @property
    def label(self) -> str:
        """What the step does to what, for messages: ``score snr5/NST-1 ds``."""
        return self.key.replace(":", " ")

    def shell(self, vbeam: Sequence[str] = ("vbeam",)) -> str:
        """The step as a shell command line (what ``make -n`` would print)."""
        line = shlex.join([*vbeam, *self.argv])
        return f"{line} > {shlex.quote(self.stdout)}" if self.stdout else line


def _expand(template: str, fields: Mapping[str, Any]) -> list[str]:
    if template.startswith("{") and template.endswith("*}"):
        return [str(v) for v in fields[template[1:-2]]]
    text = template.format(**fields)
    return [text] if text else []


def _all(templates: Iterable[str], fields: Mapping[str, Any]) -> tuple[str, ...]:
    return tuple(token for t in templates for token in _expand(t, fields))


def make_step(kind: str, key: str, deps: Iterable[str] = (), take: str | None = None, **fields: Any) -> Step:
    """The step of rule ``kind`` with ``fields`` (the template values), named ``key``."""
    rule = KINDS[kind]
    fields = {"take": take, **fields}
    manifest = tuple((stream, None if k is None else k.format(**fields)) for stream, k in rule.manifest)
    return Step(key=key, kind=kind, argv=_all(rule.argv, fields), inputs=_all(rule.inputs, fields),
                outputs=_all(rule.outputs, fields),
                stdout=None if rule.stdout is None else rule.stdout.format(**fields),
                mkdirs=_all(rule.mkdirs, fields), deps=tuple(deps), take=take, manifest=manifest,
                made_by=rule.made_by)


@dataclass
class _Takes:
    """The per-take rules of the Makefile's ``take_rules`` for one results folder, and the
    recogniser every score step uses (its options, the files they name, the steps that make them)."""

    methods: tuple[str, ...]
    common: dict[str, Any]
    steps: list[Step] = field(default_factory=list)
    score_opts: tuple[str, ...] = ()
    score_deps: tuple[str, ...] = ()
    model_keys: tuple[str, ...] = ()

    def add(self, step: Step) -> Step:
        self.steps.append(step)
        return step

    def recogniser(self, model: str, name: str, train_utts: int, train_seed: int, adapt_jobs: int) -> None:
        """The Makefile's RECOGNISER: ``adapted`` trains (simulate --train -> adapt) and builds the task
        LM into ``model``, ``tasklm`` only the LM, ``bundled`` nothing (pocketsphinx's own)."""
        if name not in RECOGNISERS:
            raise UsageError(f"unknown recogniser {name!r}", hint=f"use one of {', '.join(RECOGNISERS)}")
        f = {**self.common, "model": model, "train": f"{model}/train", "map": f"{model}/map",
             "lm": f"{model}/task.lm.bin"}
        keys, opts, deps = [], [], []
        if name == "adapted":
            self.add(make_step("train", "train", [], None, train_utts=train_utts, train_seed=train_seed, **f))
            keys.append(self.add(make_step("adapt", "adapt", ["train"], None, adapt_jobs=adapt_jobs, **f)).key)
            opts += ["--hmm", f["map"]]
            deps.append(f"{f['map']}/manifest.json")
        if name in ("adapted", "tasklm"):
            keys.append(self.add(make_step("lm", "lm", [], None, **f)).key)
            opts += ["--lm", f["lm"]]
            deps.append(f["lm"])
        self.score_opts, self.score_deps, self.model_keys = tuple(opts), tuple(deps), tuple(keys)

    def take(self, where: str, dir_: str, cond: str, extract: str, evaluate: bool) -> tuple[list[str], str]:
        """track, beamform, score, the tracking table (and with ``evaluate`` eval) of ``dir_/cond``;
        returns the score keys and the tracking key."""
        take = f"{dir_}/{cond}"
        f = {**self.common, "dir": dir_, "cond": cond}
        track = self.add(make_step("track", f"track:{where}", [extract], take, **f)).key
        scores, beams = [], []
        for m in self.methods:
            base = m.removesuffix(POSTFILTER)
            aoi = [f"{take}/aoi.csv"] if base.endswith("-aoi") else []
            deps = [extract, track] if aoi else [extract]
            beam = self.add(make_step("beamform", f"beamform:{where}:{m}", deps, take, method=m, base=base,
                                      postfilter=["--postfilter"] if base != m else [], aoi=aoi, **f))
            beams.append(beam)
            scores.append(self.add(make_step(
                "score", f"score:{where}:{m}", [beam.key, *self.model_keys], take, method=m,
                score_opts=self.score_opts, score_deps=self.score_deps, **f)).key)
        if evaluate:
            self.add(make_step("eval", f"eval:{where}", [b.key for b in beams], take,
                               out=f"{dir_}/eval/{cond}.csv", beams=[b.outputs[0] for b in beams], **f))
        return scores, self.add(make_step("tracking", f"tracking:{where}", [track], take,
                                          out=f"{dir_}/tracking/{cond}.csv", **f)).key

    def report(self, key: str, deps: Sequence[str], take_dirs: Sequence[str], out: str) -> Step:
        """``vbeam report`` of the takes ``take_dirs`` (every method's score of each) into ``out``."""
        return self.add(make_step("report", key, deps, None, out=out, takes=list(take_dirs),
                                  scores=[f"{t}/scores/{m}.json" for t in take_dirs for m in self.methods],
                                  **self.common))


def _check_names(what: str, values: Sequence[Any]) -> None:
    if not values:
        raise UsageError(f"no {what} given", hint=f"give at least one {what}")
    dupes = sorted({str(v) for v in values if list(values).count(v) > 1})
    if dupes:
        raise UsageError(f"{what} given twice: {', '.join(dupes)}", hint=f"name each {what} once")


def _check_baseline(baseline: str, methods: Sequence[str]) -> None:
    if baseline not in methods:
        raise UsageError(f"the baseline {baseline!r} is not one of the methods ({', '.join(methods)})",
                         hint="add it with --method or choose another --baseline")


def reproduction(results: str | os.PathLike[str], *, utts: int, snrs: Sequence[int | float],
                 conditions: Sequence[str], methods: Sequence[str], seed: int, baseline: str,
                 score_jobs: int = 1, recogniser: str = REPRODUCE_DEFAULTS["recogniser"],
                 train_utts: int = REPRODUCE_DEFAULTS["train_utts"], train_seed: int | None = None,
                 adapt_jobs: int = REPRODUCE_DEFAULTS["adapt_jobs"], quiet: bool = True) -> list[Step]:
    """The graph of ``make reproduce``: the recogniser once (``recogniser``; ``train_seed`` defaults to
    ``seed`` as TRAIN_SEED does), the images of each condition once, then per SNR mix -> extract ->
    track -> beamform (METHOD+pf: with the post-filter) -> score -> report, the pooled report over
    every take, curves, eval, tracking, summary (the rules of the Makefile, same files)."""
    for what, values in (("SNR", snrs), ("condition", conditions), ("method", methods)):
        _check_names(what, values)
    _check_baseline(baseline, methods)
    root = str(results)
    takes = _Takes(tuple(methods), {"q": "-q" if quiet else "", "score_jobs": score_jobs,
                                    "baseline": baseline, "root": root})
    takes.recogniser(f"{root}/model", recogniser, train_utts, seed if train_seed is None else train_seed,
                     adapt_jobs)
    for cond in conditions:
        takes.add(make_step("images", f"images:{cond}", [], None, cond=cond, utts=utts, seed=seed,
                            images=f"{root}/images/{cond}", **takes.common))
    reports, evals, trackings, report_keys, eval_keys, tracking_keys, all_scores = [], [], [], [], [], [], []
    for snr in snrs:
        dir_ = f"{root}/snr{_num(snr)}"
        scores = []
        for cond in conditions:
            where = f"snr{_num(snr)}/{cond}"
            f = {**takes.common, "dir": dir_, "cond": cond, "bag": f"{dir_}/bags/{cond}.bag"}
            mix = takes.add(make_step("mix", f"mix:{where}", [f"images:{cond}"], None, snr=_num(snr),
                                      images=f"{root}/images/{cond}", truth=f"{dir_}/bags/{cond}.truth", **f))
            ext = takes.add(make_step("extract", f"extract:{where}", [mix.key], f"{dir_}/{cond}", **f))
            scores += takes.take(where, dir_, cond, ext.key, evaluate=True)[0]
            tracking_keys.append(f"tracking:{where}")
            eval_keys.append(f"eval:{where}")
            evals.append(f"{dir_}/eval/{cond}.csv")
            trackings.append(f"{dir_}/tracking/{cond}.csv")
        report = takes.report(f"report:snr{_num(snr)}", scores, [f"{dir_}/{c}" for c in conditions],
                              f"{dir_}/report")
        report_keys.append(report.key)
        reports.append(f"{dir_}/report/report.csv")
        all_scores += scores
    takes.report("report:pooled", all_scores, [f"{root}/snr{_num(s)}/{c}" for s in snrs for c in conditions],
                 f"{root}/pooled")
    pairs = [f"{_num(s)}={r}" for s, r in zip(snrs, reports, strict=True)]
    takes.add(make_step("curves", "curves", report_keys, None, dir=root, pairs=pairs, reports=reports,
                        **takes.common))
    takes.add(make_step("concat", "concat:eval", eval_keys, None, parts=evals, out=f"{root}/eval.csv"))
    takes.add(make_step("concat", "concat:tracking", tracking_keys, None, parts=trackings,
                        out=f"{root}/tracking.csv"))
    pooled = f"{root}/pooled/pooled.csv"
    takes.add(make_step(
        "summary", "summary", [*report_keys, "curves", "concat:eval", "concat:tracking", "report:pooled"], None,
        reports=reports, curves_opt=["--curves", f"{root}/wer_vs_snr.csv"], eval_opt=["--eval", f"{root}/eval.csv"],
        pooled_opt=["--pooled", pooled], tracking=f"{root}/tracking.csv", out=f"{root}/summary.md",
        extra=[f"{root}/wer_vs_snr.csv", f"{root}/eval.csv", pooled, *(str(Path(r).with_suffix(".md")) for r in reports)],
        **takes.common))
    return takes.steps


#: What an archive's run writes beside its takes (folders and files): no bag may be named like one
#: (the Makefile's BAGS rules refuse the same names).
ARCHIVE_FOLDERS = ("model", "report", "logs", "tracking", "tracking.csv", "summary.md")


def archive(bags: Sequence[str | os.PathLike[str]], refs: Sequence[str | os.PathLike[str]],
            out: str | os.PathLike[str], *, methods: Sequence[str], baseline: str,
            truths: Sequence[str | os.PathLike[str]] = (), score_jobs: int = 1,
            recogniser: str = REPRODUCE_DEFAULTS["recogniser"], train_utts: int = REPRODUCE_DEFAULTS["train_utts"],
            train_seed: int = REPRODUCE_DEFAULTS["seed"], adapt_jobs: int = REPRODUCE_DEFAULTS["adapt_jobs"],
            quiet: bool = True) -> list[Step]:
    """A lab's own bags (the Makefile's ``BAGS=... REFS=... [TRUTHS=...]`` rules with ``RESULTS=OUT``):
    the recogniser once (into OUT/model/), extract -> track -> every method -> score and the tracking
    row per bag, then one report over all takes (OUT/<bag name>/, OUT/report/), OUT/tracking.csv and
    OUT/summary.md.  Tracking and summary run with or without ground truth: without it the tracked
    |AOI| and the tracked fraction are still results (the truth's columns are n/a)."""
    names = [Path(b).stem for b in bags]
    _check_names("bag", names)
    _check_names("method", methods)
    taken = sorted(set(names) & set(ARCHIVE_FOLDERS))
    if taken:
        raise UsageError(f"a bag named {taken[0]!r} would be written over OUT/{taken[0]} (the run's own output)",
                         hint="rename or link the bag under another name")
    if len(refs) != len(bags):
        raise UsageError(f"give one reference (--refs) per bag: {len(bags)} bags, {len(refs)} references",
                         hint="repeat --refs once per bag, in the bags' order")
    if truths and len(truths) != len(bags):
        raise UsageError(f"give ground truth (--truth) for every bag or none: {len(bags)} bags, "
                         f"{len(truths)} truths", hint="repeat --truth once per bag, in the bags' order")
    _check_baseline(baseline, methods)
    root = str(out)
    takes = _Takes(tuple(methods), {"q": "-q" if quiet else "", "score_jobs": score_jobs,
                                    "baseline": baseline, "root": root})
    takes.recogniser(f"{root}/model", recogniser, train_utts, train_seed, adapt_jobs)
    scores, trackings, tracking_keys = [], [], []
    for i, bag in enumerate(bags):
        cond = names[i]
        truth_opt = ["--truth", str(truths[i])] if truths else []
        ext = takes.add(make_step("extract-bag", f"extract:{cond}", [], f"{root}/{cond}", bag=str(bag),
                                  refs=str(refs[i]), truth_opt=truth_opt, **takes.common))
        score_keys, tracking = takes.take(cond, root, cond, ext.key, evaluate=False)
        scores += score_keys
        tracking_keys.append(tracking)
        trackings.append(f"{root}/tracking/{cond}.csv")
    report = takes.report("report", scores, [f"{root}/{c}" for c in names], f"{root}/report")
    takes.add(make_step("concat", "concat:tracking", tracking_keys, None, parts=trackings,
                        out=f"{root}/tracking.csv"))
    takes.add(make_step("summary", "summary", [report.key, "concat:tracking"], None,
                        reports=[f"{root}/report/report.csv"], curves_opt=[], eval_opt=[], pooled_opt=[],
                        extra=[f"{root}/report/report.md"], tracking=f"{root}/tracking.csv",
                        out=f"{root}/summary.md", **takes.common))
    return takes.steps


def _num(value: int | float) -> str:
    """An SNR as the Makefile writes it (``5``, not ``5.0``)."""
    return f"{value:g}" if isinstance(value, float) else str(value)


def check_graph(steps: Sequence[Step]) -> None:
    """Every dependency names a step, and no two steps write the same file."""
    keys = {s.key for s in steps}
    writers: dict[str, str] = {}
    for step in steps:
        missing = [d for d in step.deps if d not in keys]
        if missing:
            raise ValueError(f"{step.key}: depends on unknown steps {missing}")
        for out in step.outputs:
            if out in writers:
                raise ValueError(f"{out}: written by {writers[out]} and {step.key}")
            writers[out] = step.key
