"""The one text normalisation applied to references and hypotheses alike.

Steps, in order (docs/scoring.md):

1. lower case (Unicode ``str.lower``);
2. Kaldi noise and filler tokens removed: any whitespace-separated token
   wholly inside ``<...>``, ``[...]`` or ``{...}`` (``<unk>``, ``<sil>``,
   ``[noise]``, ``[laughter]``, ``<spoken_noise>``...), and pocketsphinx's
   ``++garbage++`` fillers;
3. optionally (``spell_numbers``) digit strings spelled out in words:
   cardinals (``1,200`` -> ``one thousand two hundred``), decimals
   (``3.5`` -> ``three point five``), ordinals (``21st`` -> ``twenty first``);
4. punctuation removed: every character that is not a letter, a digit, an
   apostrophe or white space becomes a space (so ``twenty-one`` is two
   words); apostrophes are kept inside words (``don't``) and dropped at
   their ends (``'quoted'`` -> ``quoted``);
5. white space collapsed.

The same function serves references and hypotheses, so neither side can be
favoured.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

NORMALISATION_VERSION = "1"

_NOISE = re.compile(r"^(<[^<>]*>|\[[^\[\]]*\]|\{[^{}]*\}|\+\+[^+]*\+\+)$")
_NUMBER = re.compile(r"(?<![\w.])(\d{1,3}(?:,\d{3})+|\d+)(?:\.(\d+))?(st|nd|rd|th)?(?![\w])")
_NOT_WORD = re.compile(r"[^\w\s']|_")
_EDGE_APOSTROPHES = re.compile(r"(?<!\w)'+|'+(?!\w)")

_ONES = ["zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten", "eleven", "twelve", "thirteen", "fourteen", "fifteen", "sixteen", "seventeen", "eighteen", "nineteen"]
_TENS = ["_", "_", "twenty", "thirty", "forty", "fifty", "sixty", "seventy", "eighty", "ninety"]
_SCALES = ((10**12, "trillion"), (10**9, "billion"), (10**6, "million"), (1000, "thousand"))
_ORDINAL = {"one": "first", "two": "second", "three": "third", "five": "fifth", "eight": "eighth",
            "nine": "ninth", "twelve": "twelfth"}


@dataclass(frozen=True)
class Normalisation:
    """Parameters of the normalisation, stored with every score."""

    spell_numbers: bool = False

    def describe(self) -> dict[str, object]:
        return {
            "version": NORMALISATION_VERSION,
            "lower_case": True,
            "noise_tokens_removed": "<...> [...] {...} ++...++",
            "punctuation_removed": True,
            "spell_numbers": self.spell_numbers,
        }

    def __call__(self, text: str) -> str:
        return normalise(text, self.spell_numbers)


def number_words(n: int) -> str:
    """A non-negative integer in English words (``1200`` -> ``one thousand two hundred``)."""
    if n < 20:
        return _ONES[n]
    if n < 100:
        tens, ones = divmod(n, 10)
        return _TENS[tens] + (f" {_ONES[ones]}" if ones else "")
    if n < 1000:
        hundreds, rest = divmod(n, 100)
        return f"{_ONES[hundreds]} hundred" + (f" {number_words(rest)}" if rest else "")
    for scale, name in _SCALES:
        if n >= scale:
            high, rest = divmod(n, scale)
            return f"{number_words(high)} {name}" + (f" {number_words(rest)}" if rest else "")
    raise AssertionError("unreachable")  # pragma: no cover


def ordinal_words(n: int) -> str:
    """``21`` -> ``twenty first``."""
    words = number_words(n).split()
    last = words[-1]
    if last in _ORDINAL:
        words[-1] = _ORDINAL[last]
    elif last.endswith("y"):
        words[-1] = last[:-1] + "ieth"
    else:
        words[-1] = last + "th"
    return " ".join(words)


def _spell(match: re.Match[str]) -> str:
    whole = int(match.group(1).replace(",", ""))
    if match.group(3) and not match.group(2):
        return f" {ordinal_words(whole)} "
    words = number_words(whole)
    if match.group(2):
        words += " point " + " ".join(_ONES[int(d)] for d in match.group(2))
    return f" {words} "


def normalise(text: str, spell_numbers: bool = False) -> str:
    """Normalise one transcript (see the module docstring for the steps)."""
    tokens = [t for t in text.lower().split() if not _NOISE.match(t)]
    out = " ".join(tokens)
    if spell_numbers:
        out = _NUMBER.sub(_spell, out)
    out = _NOT_WORD.sub(" ", out)
    out = _EDGE_APOSTROPHES.sub("", out)
    return " ".join(out.split())
