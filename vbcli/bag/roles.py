"""The role table: which messages of a bag go into which sink (``vbcli.bag.sinks``).

A role names the message types it reads, the option that names its topic, and its sink;
``select_topics`` picks each role's topic (the option's, the only candidate, a preferred name),
and the take's ``source.topics`` lists them under the role's name.  Audio (one topic or one per
channel, placed on a sample clock) and its AudioInfo are chosen first and read by their own sinks
(``vbcli.bag.sinks.audio``, ``vbcli.bag.sinks.audioinfo``), which ``vbcli.bag.extract`` builds.

Adding a message type: a sink module, an entry here (``ROLES.append`` or ``register``), and the
stream it writes in docs/format.md (docs/extending.md shows a worked example).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from vbcli.bag.base import BagSource
from vbcli.bag.options import NONE, ExtractOptions
from vbcli.bag.sinks import Context, Sink
from vbcli.bag.sinks.camera import CameraInfoSink
from vbcli.bag.sinks.frames import FramesSink
from vbcli.bag.sinks.joints import JointsSink
from vbcli.bag.sinks.tf import TfSink
from vbcli.bag.topics import IMAGE_TYPES, image_preference, pick, pick_audio, pick_info
from vbcli.bag.types import CAMERA_INFO, JOINT_STATE, TF_MESSAGE

Prefer = Callable[[BagSource, dict[str, str | None]], Sequence[str]]


@dataclass(frozen=True)
class Role:
    """One kind of message and where it goes.

    ``name``: the key in ``source.topics``; ``types``: the message types it reads; ``what``: how
    messages call it; ``option``: the ``ExtractOptions`` field naming its topic (None: always
    chosen automatically) and ``flag`` its command-line option; ``sink``: ``(context, topic) ->
    Sink``; ``prefer``: preferred topics when several carry its types, given the topics of the
    roles before it.
    """

    name: str
    types: tuple[str, ...]
    what: str
    sink: Callable[[Context, str], Sink]
    option: str | None = None
    flag: str = ""
    prefer: Prefer = field(default=lambda src, chosen: ())


def _beside_image(src: BagSource, chosen: dict[str, str | None]) -> list[str]:
    """The CameraInfo beside the image: /cam/rgb/image_raw[/compressed] -> /cam/rgb/camera_info."""
    image = chosen.get("image")
    return [image.removesuffix("/compressed").rsplit("/", 1)[0] + "/camera_info"] if image else []


ROLES: list[Role] = [
    Role("image", IMAGE_TYPES, "image", FramesSink, "image_topic", "--image-topic",
         lambda src, chosen: image_preference(src)),
    Role("camera_info", (CAMERA_INFO,), "camera info", CameraInfoSink, "camera_info_topic", "--camera-info-topic",
         _beside_image),
    Role("joints", (JOINT_STATE,), "joint state", JointsSink, "joint_topic", "--joint-topic",
         lambda src, chosen: ["/joint_states"]),
    Role("tf", (TF_MESSAGE,), "tf", TfSink, "tf_topic", "--tf-topic", lambda src, chosen: ["/tf"]),
]


def register(role: Role) -> Role:
    """Add a role to the table (after the built-in ones); a role of that name is replaced."""
    ROLES[:] = [r for r in ROLES if r.name != role.name] + [role]
    return role


@dataclass(frozen=True)
class Topics:
    """The topics chosen: ``audio`` (one, or one per channel in channel order), its AudioInfo, and
    each role's (``roles``: role name -> topic, None when the bag has none or it was skipped)."""

    audio: list[str]
    audio_info: str | None
    roles: dict[str, str | None]

    def chosen(self) -> dict[str, str]:
        """Role -> topic of what will be read (``source.topics`` without the audio)."""
        return {k: v for k, v in self.roles.items() if v}


def select_topics(src: BagSource, opts: ExtractOptions) -> Topics:
    audio = pick_audio(src, opts.audio_topic)
    info = pick_info(src, opts.audio_info_topic, audio) if audio else None
    roles: dict[str, str | None] = {}
    for role in ROLES:
        option: Any = getattr(opts, role.option) if role.option else None
        roles[role.name] = pick(src, option, role.types, role.what, role.flag or f"the {role.name} topic",
                                prefer=list(role.prefer(src, roles)))
    return Topics(audio, info, roles)


__all__ = ["NONE", "ROLES", "Role", "Topics", "register", "select_topics"]
