"""``vbeam compare A.json B.json ...``: is B better than the baseline A, and is it real?"""

from __future__ import annotations

import click

from vbcli.commands._scoring import bootstrap_options, run_compare
from vbcli.commands.options import common_options, overwrite_option


@click.command("compare")
@click.argument("scores", nargs=-1, required=True, metavar="BASELINE.json SYSTEM.json...")
@click.option("-o", "--output", metavar="FILE|-", help="Also write the comparison as JSON ('-': stdout).")
@bootstrap_options
@overwrite_option
@common_options
def command(scores: tuple[str, ...], output: str | None, resamples: int, seed: int, overwrite: bool) -> None:
    """Compare systems scored on the same utterances against the first (the baseline).

    The first score is the baseline; at least one more is needed.  Per system: relative WER change (%, negative = better), the paired-bootstrap
    probability that it beats the baseline (Bisani & Ney 2004, as Kaldi's
    compute-wer-bootci) with the 95 % interval of the WER difference
    (percentage points), and two matched-pairs tests with two-sided p-values:
    MAPSSWE (utterances as segments, as sclite) and a sign test on
    per-utterance errors.
    """
    run_compare(scores, output, resamples, seed, overwrite)
