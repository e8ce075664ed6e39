"""The small grammar that generated the ``grammar`` robot commands of ``sentences.tsv``'s train split.

Run ``python vbcli/data/make_commands.py`` to print them (one per line, in the
file's order).  A template is drawn uniformly, then its slots uniformly;
repeats and every sentence of the file that the grammar did not make (the
test split and the hand-written training sentences, compared after the scoring
normalisation) are skipped, so no generated command equals a test sentence.  The objects and
places extend those of the test split's commands: it is the same robot in the
same house.  ``tests/sim/test_sentences.py`` checks that the file holds exactly
this output.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np

from vbcli.asr.normalise import normalise as _key

SEED = 14
COUNT = 600

# (name, plural)
OBJECTS = [
    ("red cup", False), ("black bag", False), ("remote control", False), ("water glass", False),
    ("towel", False), ("plate", False), ("newspaper", False), ("small box", False), ("keys", True),
    ("coffee mug", False), ("blue bottle", False), ("green book", False), ("yellow ball", False),
    ("apple", False), ("phone", False),
    ("white cup", False), ("tea cup", False), ("cereal box", False), ("orange", False),
    ("banana", False), ("sponge", False), ("scissors", True), ("notebook", False), ("tablet", False),
    ("glasses", True), ("bowl", False), ("spoon", False), ("pillow", False), ("blanket", False),
    ("umbrella", False), ("shoes", True), ("laptop", False), ("magazine", False), ("red pen", False),
    ("milk bottle", False),
]
ROOMS = ["kitchen", "office", "bedroom", "living room", "dining room", "hallway", "bathroom", "garage"]
PLACES = ROOMS + ["window", "charging station", "front door", "back door", "sofa", "shelf", "table",
                  "desk", "counter", "bookshelf"]
SURFACES = ["table", "sofa", "shelf", "desk", "counter", "bed", "chair", "floor"]

TEMPLATES = [
    "Take the {X} to the {P}.", "Take the {X}.", "Put the {X} on the {S}.", "Put down the {X}.",
    "Pick up the {X}.", "Bring me the {X}.", "Hand me the {X}.", "Find the {X}.", "Look at the {X}.",
    "Go and get the {X}.", "Go to the {P}.", "Please go to the {P} now.", "Return to the {P}.",
    "Follow me to the {P}.", "Move to the {P} and wait there.", "Drive slowly to the {P}.",
    "Turn around and go to the {P}.",
    "Carry the {X} to the {P}.", "Bring the {X} to the {P}.", "Leave the {X} on the {S}.",
    "Put the {X} next to the {Y}.", "Where {BE} the {X}.", "Can you find the {X}.",
    "Please bring me the {X}.", "Go to the {R} and bring me the {X}.",
    "Go to the {R} and pick up the {X}.", "Look for the {X} in the {R}.",
    "Put the {X} back on the {S}.", "Show me the {X}.", "Give me the {X}.",
    "Fetch the {X} from the {R}.", "Wait for me in the {R}.", "Drive to the {P}.",
    "Go back to the {P}.", "Move slowly to the {P}.", "Take the {X} from the {S}.",
    "Clean the {S} in the {R}.",
]


def other_sentences(tsv: Path) -> set[str]:
    """The normalised sentences of ``tsv`` that are not the grammar's."""
    with open(tsv, encoding="utf-8", newline="") as handle:
        rows = [r for r in csv.reader(handle, delimiter="\t") if r and not r[0].startswith("#")]
    return {_key(r[4]) for r in rows[1:] if r[3] != "grammar"}


def commands(exclude: set[str], count: int = COUNT, seed: int = SEED) -> list[str]:
    rng = np.random.default_rng(seed)
    out: list[str] = []
    seen = set(exclude)
    while len(out) < count:
        template = TEMPLATES[int(rng.integers(len(TEMPLATES)))]
        x, plural = OBJECTS[int(rng.integers(len(OBJECTS)))]
        y = OBJECTS[int(rng.integers(len(OBJECTS)))][0]
        if "{Y}" in template and y == x:
            continue
        sentence = template.format(X=x, Y=y, BE="are" if plural else "is",
                                   P=PLACES[int(rng.integers(len(PLACES)))],
                                   R=ROOMS[int(rng.integers(len(ROOMS)))],
                                   S=SURFACES[int(rng.integers(len(SURFACES)))])
        if _key(sentence) not in seen:
            seen.add(_key(sentence))
            out.append(sentence)
    return out


if __name__ == "__main__":
    here = Path(__file__).resolve().parent
    sys.stdout.write("".join(f"{c}\n" for c in commands(other_sentences(here / "sentences.tsv"))))
