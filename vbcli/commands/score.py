"""``vbeam score``: decode audio, measure WER against references, and say whether a difference is real."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import click

from vbcli.asr.decoders import DECODERS
from vbcli.commands._registry import given_options, given_paths, registry_epilog, registry_options
from vbcli.commands._scoring import bootstrap_options, run_compare, run_report
from vbcli.commands.options import (
    choice_of,
    common_options,
    finite,
    guard_outputs,
    jobs_option,
    overwrite_option,
    progress,
    resolve_jobs,
)
from vbcli.errors import UsageError
from vbcli.fsio import check_writable, write_text

LOG = logging.getLogger("vbcli.commands.score")


@click.command("score", epilog=registry_epilog(DECODERS, "Decoders"))
@click.argument("inputs", nargs=-1, metavar="[TAKE | AUDIO.wav | - | SCORE.json...]")
@click.option("--beam", metavar="NAME", help="Score the take's beams/NAME.wav (e.g. ds-aoi).")
@click.option("--channel", type=click.IntRange(min=1), help="Score channel N (1-based) of the take's audio.wav or the WAV.")
@click.option("--refs", metavar="PATH", help="References: a Kaldi directory (text, segments, utt2spk), a Kaldi "
              "text file, or an STM file (*.stm). Default: the take's refs/.")
@click.option("--segments", type=click.Path(dir_okay=False), help="Kaldi segments file (utt rec start end, seconds).")
@click.option("--utt2spk", type=click.Path(dir_okay=False), help="Kaldi utt2spk file.")
@click.option("--speaker", "speakers", multiple=True, metavar="NAME",
              help="Score only this speaker's utterances (utt2spk; repeatable).")
@click.option("--no-segments", is_flag=True, help="Ignore segments: energy segmentation, marked unreliable.")
@click.option("--collar", type=finite(min=0), default=0.1, show_default=True,
              help="Seconds added before and after each segment (clipped to the audio).")
@click.option("--decoder", type=choice_of(DECODERS), default="pocketsphinx", show_default=True,
              help="Speech decoder.")
@registry_options(DECODERS)
@click.option("--system", help="System name (default: the beam name, chN, or the file's stem).")
@click.option("--condition", help="Condition name for reports (default: the take's directory name).")
@click.option("--spell-numbers", is_flag=True, help="Normalisation: spell digits out as words.")
@click.option("--details", is_flag=True, help="Per-utterance alignments: in the JSON and printed (.pra style).")
@click.option("--trn", "trn_dir", type=click.Path(file_okay=False), help="Write ref.trn and hyp.trn (for sclite) here.")
@click.option("-o", "--output", metavar="FILE|-", help="Write the score JSON here ('-': stdout). "
              "A take's score is always stored as scores/<system>.json.")
@bootstrap_options
@click.option("--compare", "do_compare", is_flag=True, help="Compare score JSONs (the first is the baseline), "
              "as vbeam compare.")
@click.option("--report", "do_report", is_flag=True, help="Report on score JSONs or takes, as vbeam report "
              "(Markdown on stdout, or -o DIR for report.md, report.csv, wer.png, pooled.csv).")
@click.option("--baseline", default="beamformit", show_default=True, help="--report: the baseline method.")
@overwrite_option
@jobs_option(0)
@common_options
def command(inputs: tuple[str, ...], beam: str | None, channel: int | None, refs: str | None,
            segments: str | None, utt2spk: str | None, speakers: tuple[str, ...], no_segments: bool, collar: float, decoder: str,
            system: str | None, condition: str | None, spell_numbers: bool, details: bool, trn_dir: str | None,
            output: str | None, resamples: int, seed: int, do_compare: bool, do_report: bool, baseline: str,
            overwrite: bool, jobs: int, **given: Any) -> None:
    """Decode AUDIO (a take's beam or channel, a WAV, or - for a WAV on stdin) and score it.

    \b
    vbeam score TAKE --beam ds-aoi          scores beams/ds-aoi.wav against refs/, stores scores/ds-aoi.json
    vbeam score TAKE --channel 1            a raw channel of audio.wav
    vbeam score AUDIO.wav --refs DIR -o result.json
    vbeam score TAKE --decoder hyp --hyp hyp.txt --system kaldi
    vbeam score [AUDIO.wav] --decoder hyp --hyp hyp.txt --refs DIR   (audio optional, not decoded)
    vbeam score --compare A.json B.json     (as vbeam compare)
    vbeam score --report TAKE1 TAKE2 -o out (as vbeam report)

    WER is 100 (S+D+I)/N in percent after one normalisation of reference and
    hypothesis alike (docs/scoring.md); the 95 % interval is a bootstrap over
    utterances.
    """
    from vbcli.asr.decoders import DecoderSpec, check_decoder
    from vbcli.asr.evaluate import evaluate, format_score, score_document
    from vbcli.asr.normalise import Normalisation
    from vbcli.asr.pipeline import (
        audio_identity,
        load_references,
        resolve_audio,
        select_speakers,
        store_score,
    )
    from vbcli.asr.scoring import format_pra, trn_lines
    from vbcli.asr.segment import AudioSource
    from vbcli.take import SCORES_DIR, Take

    options = given_options(DECODERS, given)
    if do_compare and do_report:
        raise UsageError("give either --compare or --report")
    if do_compare:
        run_compare(inputs, output, resamples, seed, overwrite)
        return
    if do_report:
        run_report(inputs, baseline, output, resamples, seed, overwrite)
        return
    guard_outputs([*inputs, refs, segments, utt2spk, *given_paths(DECODERS, options)],
                  [output, *((Path(trn_dir) / n for n in ("ref.trn", "hyp.trn")) if trn_dir else ())])
    spec = DecoderSpec(decoder, **options)
    info = check_decoder(spec)
    hyp = options.get("hyp")
    if len(inputs) > 1:
        raise UsageError(f"score takes one TAKE or AUDIO, got {len(inputs)}", hint="did you mean --compare?")
    if not inputs and info.needs_audio:
        raise UsageError("give a TAKE, an AUDIO file or - (a WAV on stdin)")
    source = None
    take = None
    default_system = Path(hyp).stem if hyp else "hyp"
    audio_meta: dict[str, object] = {}
    if inputs:
        target = inputs[0]
        if info.needs_audio or beam or channel:
            choice = resolve_audio(target, beam, channel)
            take, default_system = choice.take, choice.system
            source = AudioSource(choice.path, choice.channel)
            audio_meta = {"path": source.name, "channel": source.channel + 1, "sha256": source.sha256,
                          "sample_rate_hz": source.rate, "samples": source.samples}
        elif target != "-" and Path(target).is_dir():
            take = Take.open(target)
        else:  # the audio the hypotheses are of, identified in the score but not decoded
            audio_meta = audio_identity(target)
    name = system or default_system
    cond = condition if condition is not None else (take.path.name if take is not None else "")
    if take is not None:
        check_writable(take.file(f"{SCORES_DIR}/{name}.json"), overwrite)
    if output not in (None, "-"):
        check_writable(Path(str(output)), overwrite)
    if trn_dir is not None:
        for name_trn in ("ref.trn", "hyp.trn"):
            check_writable(Path(trn_dir) / name_trn, overwrite)
    utts, ref_paths = load_references(take, refs, segments, utt2spk, use_segments=not no_segments)
    utts, left_out = select_speakers(utts, speakers,
                                     ref_paths.get("utt2spk") or ref_paths.get("stm") or ref_paths["text"])
    refs_doc: dict[str, Any] = {**ref_paths, "speakers": list(speakers)} if speakers else ref_paths
    norm = Normalisation(spell_numbers)
    with progress("decode", "s") as bar:
        ev = evaluate(utts, spec, source, collar, resolve_jobs(jobs), norm, resamples, seed, bar, left_out)
    doc = score_document(ev, name, spec, norm, cond, audio_meta, refs_doc, details)
    text = json.dumps(doc, indent=2) + "\n"
    if take is not None:
        params = {"decoder": spec.describe(), "collar_s": collar, "spell_numbers": spell_numbers,
                  "segmentation": ev.segmentation, "resamples": resamples, "seed": seed}
        inputs_hashed = [str(p) for p in [audio_meta.get("path"), hyp, *ref_paths.values()] if p]
        where = store_score(take, name, doc, overwrite, params, inputs_hashed)
        LOG.info("stored %s", where)
    if output is not None:
        write_text(output, text, overwrite=overwrite)
    if trn_dir is not None:
        ref_trn, hyp_trn = trn_lines(ev.score.utterances)
        write_text(Path(trn_dir) / "ref.trn", ref_trn, overwrite=overwrite)
        write_text(Path(trn_dir) / "hyp.trn", hyp_trn, overwrite=overwrite)
    if output != "-":
        click.echo(format_score(doc), nl=False)
        if details:
            click.echo("")
            click.echo(format_pra(ev.score.utterances), nl=False)
