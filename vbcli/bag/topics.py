"""Which topic of a bag carries what (``select_topics``): one audio topic or one per channel, its
AudioInfo, and a topic per role of the role table (``vbcli.bag.roles``), each chosen by its option,
as the only candidate, a preferred name, or refused as ambiguous."""

from __future__ import annotations

import fnmatch
import logging
import os
import re
from collections.abc import Sequence
from typing import Any

from vbcli.bag.audio import channel_number
from vbcli.bag.base import BagSource
from vbcli.bag.options import NONE
from vbcli.bag.types import AUDIO_DATA, AUDIO_DATA_STAMPED, AUDIO_INFO, COMPRESSED_IMAGE, IMAGE
from vbcli.errors import BagError, UsageError

LOG = logging.getLogger("vbcli.bag")

AUDIO_TYPES = (AUDIO_DATA_STAMPED, AUDIO_DATA)
IMAGE_TYPES = (COMPRESSED_IMAGE, IMAGE)


def topic_table(src: BagSource) -> str:
    return "\n".join(f"  {t.topic}  [{t.msgtype}, {t.count} messages]" for t in src.topics())


def norm(topic: str) -> str:
    return topic if topic.startswith("/") else "/" + topic


def conns_by_topic(src: BagSource) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {}
    for conn in src.connections:
        out.setdefault(conn.topic, []).append(conn)
    return out


def pick(src: BagSource, option: str | None, types: Sequence[str], role: str, flag: str,
          prefer: Sequence[str] = (), required: bool = False) -> str | None:
    """The topic for ``role``: the option's, the only candidate, a preferred one, or an error."""
    topics = conns_by_topic(src)
    if option == NONE:
        return None
    if option is not None:
        name = norm(option)
        if name not in topics:
            raise BagError(f"{src.name}: topic {name} is not in the bag; it has:\n{topic_table(src)}",
                           hint=f"choose one of the topics above with {flag}")
        msgtype = topics[name][0].msgtype
        if msgtype not in types:
            raise BagError(f"{src.name}: topic {name} carries {msgtype}, not {' or '.join(types)}",
                           hint=f"choose a {role} topic with {flag}")
        return name
    cands = sorted(t for t, conns in topics.items() if conns[0].msgtype in types)
    if not cands:
        if required:
            raise BagError(f"{src.name}: no {role} topic ({' or '.join(types)}) in the bag; it has:\n"
                           f"{topic_table(src)}", hint=f"name the topic with {flag}")
        return None
    if len(cands) == 1:
        return cands[0]
    for p in prefer:
        if p in cands:
            return p
    raise UsageError(
        f"{src.name}: {len(cands)} {role} topics, cannot choose: {', '.join(cands)}",
        hint=f"name one with {flag} TOPIC (or {flag} none to skip)",
    )


def pick_audio(src: BagSource, option: str | None) -> list[str]:
    """One interleaved audio topic, or several per-channel topics in channel order."""
    topics = conns_by_topic(src)
    audio = sorted(t for t, c in topics.items() if is_audio(src, c[0].msgtype))
    if option == NONE:
        return []
    if option is not None and any(ch in option for ch in "*?["):
        pattern = norm(option)
        chosen = [t for t in audio if fnmatch.fnmatchcase(t, pattern)]
        if not chosen:
            raise BagError(f"{src.name}: no audio topic matches {pattern}; the bag has:\n{topic_table(src)}",
                           hint="give --audio-topic a topic or a glob such as 'audio/channel*'")
        return channel_sorted(chosen, src)
    if option is not None:
        types = AUDIO_TYPES + tuple({c.msgtype for c in src.connections if is_audio(src, c.msgtype)})
        return [t for t in [pick(src, option, types, "audio", "--audio-topic")] if t]
    if not audio:
        return []
    if len(audio) == 1:
        return audio
    # Per-channel topics: all candidates ``<prefix><n>`` with one prefix.
    prefixes = {re.sub(r"\d+$", "", t) for t in audio}
    if len(prefixes) == 1 and all(channel_number(t) is not None and re.search(r"\d+$", t) for t in audio):
        LOG.info("audio: %d per-channel topics %s*", len(audio), prefixes.pop())
        return channel_sorted(audio, src)
    # audio_capture publishes the same audio as AudioData and AudioDataStamped: take the stamped one.
    stamped = [t for t in audio if topics[t][0].msgtype == AUDIO_DATA_STAMPED]
    if len(stamped) == 1 and len(audio) == 2:
        return stamped
    raise UsageError(
        f"{src.name}: {len(audio)} audio topics, cannot choose: {', '.join(audio)}",
        hint="name one with --audio-topic TOPIC, or a glob for one topic per channel "
        "(--audio-topic 'audio/channel*')",
    )


def channel_sorted(topics: list[str], src: BagSource) -> list[str]:
    if len(topics) == 1:
        return topics
    numbers = {t: channel_number(t) for t in topics}
    unnumbered = [t for t, n in numbers.items() if n is None]
    if unnumbered:
        raise BagError(f"{src.name}: per-channel audio topics need a channel number in the name: "
                       f"{', '.join(unnumbered)}")
    if len(set(numbers.values())) != len(topics):
        raise BagError(f"{src.name}: per-channel audio topics repeat a channel number: {', '.join(topics)}")
    return sorted(topics, key=lambda t: numbers[t])  # type: ignore[arg-type,return-value]


def pick_info(src: BagSource, option: str | None, audio: list[str]) -> str | None:
    topics = conns_by_topic(src)
    if option is not None:
        return pick(src, option, (AUDIO_INFO,), "AudioInfo", "--audio-info-topic")
    cands = sorted(t for t, c in topics.items() if c[0].msgtype == AUDIO_INFO)
    if len(cands) <= 1 or not audio:
        return cands[0] if cands else None
    # The AudioInfo in the audio topic's namespace (audio_capture: /audio/audio + /audio/audio_info).
    ref = audio[0]
    best = sorted(cands, key=lambda t: -len(os.path.commonprefix([t, ref])))
    if len(os.path.commonprefix([best[0], ref])) > len(os.path.commonprefix([best[1], ref])):
        return best[0]
    raise UsageError(f"{src.name}: {len(cands)} AudioInfo topics, cannot choose: {', '.join(cands)}",
                     hint="name one with --audio-info-topic TOPIC")


def image_preference(src: BagSource) -> list[str]:
    """``X`` and ``X/compressed`` are the same frames: prefer the compressed (as recorded)."""
    topics = conns_by_topic(src)
    imgs = [t for t, c in topics.items() if c[0].msgtype in IMAGE_TYPES]
    pairs = [t for t in imgs if t.endswith("/compressed") and t.removesuffix("/compressed") in imgs]
    if len(pairs) == 1 and len(imgs) == 2:
        return pairs
    return []


def fields(src: BagSource, msgtype: str) -> set[str]:
    fielddefs = src.typestore.fielddefs.get(msgtype)
    return {name for name, _ in fielddefs[1]} if fielddefs else set()


def is_audio(src: BagSource, msgtype: str) -> bool:
    """AudioData(Stamped), a frame that states its own format (ODAS AudioFrame), or HARK's HarkWave."""
    if msgtype in AUDIO_TYPES:
        return True
    names = fields(src, msgtype)
    return ({"data", "format", "channel_count", "sampling_frequency"} <= names) or is_hark(names)


def is_hark(names: set[str]) -> bool:
    return {"nch", "length", "src"} <= names
