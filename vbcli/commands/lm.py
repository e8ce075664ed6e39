"""``vbeam lm -o task.lm.bin``: the task language model for ``vbeam score --lm``, without test sentences."""

from __future__ import annotations

from pathlib import Path

import click

from vbcli.asr.lm import (
    VOCABULARIES,
    missing_pronunciations,
    model_format,
    save,
    split_perplexity,
    task_model,
)
from vbcli.commands.options import common_options, overwrite_option
from vbcli.fsio import STDIO, check_writable


@click.command("lm")
@click.option("-o", "--output", required=True, metavar="FILE|-",
              help="The model: NAME.lm.bin (PocketSphinx binary) or NAME.arpa (ARPA text; '-': stdout).")
@click.option("--text", "texts", multiple=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Train on this text (one sentence per line; repeatable) instead of the pool's train split.")
@click.option("--vocab", "vocabulary", type=click.Choice(VOCABULARIES), default="pool", show_default=True,
              help="pool: every word of the sentence pool (both splits, words only) and the training words; "
              "train: the training words alone.")
@click.option("--order", type=click.IntRange(1, 5), default=3, show_default=True, help="N-gram order.")
@click.option("--dict", "dictionary", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Pronunciation dictionary to check the vocabulary against [default: PocketSphinx's en-us].")
@overwrite_option
@common_options
def command(output: str, texts: tuple[Path, ...], vocabulary: str, order: int, dictionary: Path | None,
            overwrite: bool) -> None:
    """Build a task language model (interpolated modified Kneser-Ney, a trigram by default) for `vbeam score --lm`.

    By default it is trained on the train split of vbeam's sentence pool
    (vbcli/data/sentences.tsv) only: no test sentence, and no n-gram of
    order 2 or more that only test sentences contain, is in the model.  The
    vocabulary is closed over the whole pool (words only), as the paper's
    5K lexicon was closed over WSJ, so the test split has no out-of-vocabulary
    word.  Prints the model's size and the OOV rate and perplexity of the
    test split.
    """
    from vbcli.asr.decoders import DecoderSpec, pocketsphinx_paths

    fmt = model_format(output)
    if output != STDIO:
        check_writable(Path(output), overwrite)
    task = task_model(texts, vocabulary, order)
    save(task.lm, output, overwrite, task.header)
    lm = task.lm
    ppl = split_perplexity(lm)
    dict_path = str(dictionary) if dictionary else str(pocketsphinx_paths(DecoderSpec())["dict"])
    missing = missing_pronunciations(lm.vocabulary, dict_path)
    err = output == STDIO
    click.echo(f"wrote {output} ({'ARPA text' if fmt == 'arpa' else 'PocketSphinx binary'}): order {lm.order}, "
               f"n-grams {' / '.join(str(c) for c in lm.counts())}", err=err)
    click.echo(f"trained on {lm.sentences} sentences, {lm.tokens - lm.sentences} words: {task.source}", err=err)
    click.echo(f"vocabulary ({vocabulary}): {len(lm.vocabulary)} words with </s>", err=err)
    click.echo(f"test split: {ppl.sentences} sentences, {ppl.words} words, {ppl.oov} OOV "
               f"({ppl.oov_percent:.2f} %), perplexity {ppl.perplexity:.1f} (OOV words excluded)", err=err)
    if task.test_overlap:
        click.echo(f"warning: {task.test_overlap} training sentences are test sentences: scores of the test "
                   "split with this model are not fair", err=True)
    if missing:
        shown = ", ".join(missing[:10]) + (" ..." if len(missing) > 10 else "")
        click.echo(f"warning: {len(missing)} words have no pronunciation in {dict_path} "
                   f"(the decoder cannot say them): {shown}", err=True)
