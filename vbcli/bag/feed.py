"""The extract pass: every wanted message of the bag, in time order, to its topic's sink.

A message a sink cannot decode (``MessageError``) is left out and listed (``Skips``), as are the
messages a damaged chunk took with it (``BagSource.lost``); a topic none of whose messages can be
read is refused with its first error.
"""

from __future__ import annotations

import logging
from collections import defaultdict
from collections.abc import Sequence

from vbcli.bag.base import BagSource
from vbcli.bag.sinks import Sink
from vbcli.errors import MessageError
from vbcli.progress import Progress
from vbcli.take import Skipped

LOG = logging.getLogger("vbcli.bag")


def feed(src: BagSource, sinks: dict[str, Sink], start: int | None, stop: int | None,
         progress: Progress | None) -> tuple[Skipped, ...]:
    """Read the messages of ``sinks``' topics (topic -> sink) in ``[start, stop)``; the messages left out."""
    wanted = [c for c in src.connections if c.topic in sinks]
    t0 = start if start is not None else src.start_ns
    total = ((stop if stop is not None else src.end_ns) - t0) / 1e9
    skips = Skips(src)
    # (no connection wanted: no pass; the readers take an empty list for all connections)
    for conn, t, raw in src.messages(wanted, start=start, stop=stop) if wanted else ():
        skips.drain()
        nth = skips.next(conn.topic)
        try:
            sinks[conn.topic].add(t, raw)
        except MessageError as exc:
            skips.fail(conn.topic, nth, t, exc)
        else:
            skips.succeeded(conn.topic)
        if progress is not None:
            progress(max(0.0, (t - t0) / 1e9), total)
    skips.drain()
    skips.check()
    return tuple(skips.entries)


class Skips:
    """The messages the pass leaves out as unreadable (``MessageError``), and what the source lost
    (``BagSource.lost``: damaged chunks), each topic's messages counted for their index.

    A topic none of whose messages can be read is not damaged but misread (a wrong format, a
    type vbeam does not know): its first error is raised, after ``LIMIT`` failures in a row or at the end.
    """

    LIMIT = 20

    def __init__(self, src: BagSource) -> None:
        self.src = src
        self.entries: list[Skipped] = []
        self.seen: dict[str, int] = defaultdict(int)
        self.good: set[str] = set()
        self.first: dict[str, MessageError] = {}

    def next(self, topic: str) -> int:
        """The index of the topic's next message (counted)."""
        self.seen[topic] += 1
        return self.seen[topic] - 1

    def drain(self) -> None:
        """Take in what the source lost since the last message (it lies before the next one)."""
        for topic, stamp, count, reason in self.src.lost:
            index = None
            if topic is not None and count is not None:
                index = self.seen[topic]
                self.seen[topic] += count
            self.entries.append(Skipped(topic, index, stamp, reason, count))
            if len(self.entries) <= 3:
                LOG.warning("%s: %s", self.src.name, self.entries[-1].describe())
        self.src.lost.clear()

    def fail(self, topic: str, index: int, stamp: int, exc: MessageError) -> None:
        self.first.setdefault(topic, exc)
        if topic not in self.good and self.seen[topic] >= self.LIMIT:
            raise exc
        self.entries.append(Skipped(topic, index, stamp, exc.message))
        if len(self.entries) <= 3:
            LOG.warning("%s message %d (%d ns) left out: %s", topic, index, stamp, exc.message)

    def succeeded(self, topic: str) -> None:
        self.good.add(topic)

    def check(self) -> None:
        """Raise the first error of a topic that had no readable message."""
        for topic, exc in self.first.items():
            if topic not in self.good:
                raise exc


def describe_skipped(entries: Sequence[Skipped], limit: int = 5) -> str:
    """The messages left out, for the summary (the first ``limit``; take.json lists them all)."""
    total = sum(e.count or 1 for e in entries)
    shown = "; ".join(e.describe() for e in entries[:limit])
    more = f"; and {len(entries) - limit} more (source.skipped in take.json)" if len(entries) > limit else ""
    return f"{total} unreadable message{'s' if total != 1 else ''} left out: {shown}{more}"
