"""The beamformer registry of ``vbeam beamform --method``: ``BEAMFORMERS``.

Each entry names its factory (``vbcli.dsp.methods``: imported only to beamform)
and declares its own options; an entry steered by an AOI timeline
(``needs_aoi``) also takes the ``STEERING`` options, which the take-level code
(``vbcli.dsp.pipeline``) consumes: where the timeline comes from and what to
do while the target is lost.  docs/methods.md describes the methods,
docs/extending.md how to add one.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from vbcli.registry import Entry, Option, Registry


@dataclass(frozen=True)
class BeamformerEntry(Entry):
    needs_aoi: bool = False  # steered by an AOI timeline (the take's aoi.csv, --aoi FILE or --angle DEG)

    @property
    def cli_options(self) -> tuple[Option, ...]:
        return self.options + (STEERING if self.needs_aoi else ())

    @property
    def description(self) -> str:
        """The summary (what the methods' registry called it before it had one shape)."""
        return self.summary


ANGLE_HELP = "deg from the MRA, + = left"
#: The options of every AOI-steered method, consumed by the take-level code, not by the method.
STEERING = (
    Option("aoi", Path, help="AOI timeline CSV (default: the take's aoi.csv; '-' reads stdin; the columns "
           "stamp_ns,aoi_deg suffice).", metavar="FILE|-"),
    Option("angle_deg", float, help=f"a known, fixed direction ({ANGLE_HELP}) that replaces the AOI timeline.",
           flag="--angle", metavar="DEG", min=-90, max=90),
    Option("lost", str, "hold", "target lost: hold the last angle, or blend to 0 deg after --lost-timeout.",
           choices=("hold", "blend")),
    Option("lost_timeout", float, 2.0, "seconds lost before --lost blend starts (blend lasts 0.5 s).", min=0),
)
WINDOW = Option("window_ms", float, 50.0, "steering update interval (ms).", min=0, min_open=True)
CONFIG = (
    Option("config", Path, help="BeamformIt-style 'name = value' configuration file.", exists=True,
           dir_okay=False),
    Option("kaldi", bool, False, "the AMI/Kaldi settings."),
)

BEAMFORMERS: Registry[BeamformerEntry] = Registry("beamformer", "--method", [
    BeamformerEntry(
        "ref", "the reference channel alone (no beamforming)", "vbcli.dsp.methods:ref", (
            Option("channel", int, help="channel number (1-based; default: the geometry's reference).", min=1),
            Option("angle_deg", float, 0.0, f"with --postfilter: the direction ({ANGLE_HELP}) the channels are "
                   "aligned to for the post-filter's gain.", flag="--angle", metavar="DEG", min=-90, max=90),
            WINDOW,
        )),
    BeamformerEntry(
        "ds", "delay-and-sum steered to a fixed --angle (default 0 deg = the MRA)", "vbcli.dsp.methods:ds", (
            Option("angle_deg", float, 0.0, f"the steering angle ({ANGLE_HELP}).", flag="--angle", metavar="DEG",
                   min=-90, max=90),
            WINDOW,
        )),
    BeamformerEntry(
        "ds-aoi", "the paper's D&S+AOI: delay-and-sum following the AOI timeline, updated every 50 ms window",
        "vbcli.dsp.methods:ds_aoi", (WINDOW,), needs_aoi=True),
    BeamformerEntry(
        "mvdr-aoi", "MVDR steered by the AOI, noise covariance from VAD-silent frames, diagonal loading",
        "vbcli.dsp.methods:mvdr_aoi", needs_aoi=True),
    BeamformerEntry(
        "beamformit", "BeamformIt re-implemented faithfully (blind weighted delay-and-sum; --config FILE, --kaldi)",
        "vbcli.dsp.methods:beamformit", CONFIG),
    BeamformerEntry(
        "beamformit-aoi", "the paper's B+AOI: BeamformIt with the AOI timeline's delays (whole samples; "
        "--fractional)", "vbcli.dsp.methods:beamformit_aoi",
        CONFIG + (
            Option("fractional", bool, False, "keep fractional AOI delays."),
            Option("reference", int, help="the reference channel (1-based; default: the tool's choice over the "
                   "whole recording; live: the geometry's reference microphone).", min=1, metavar="CH"),
            Option("output_gain", float, help="the output gain (default: the tool's, from the whole recording; live: 1, "
                   "the microphones' level).", min=0, min_open=True),
        ), needs_aoi=True),
])


# --------------------------------------------------------------------------- the step's other choices

#: ``--format``: the beam's sample format (soundfile subtypes).
SAMPLE_FORMATS = {"int16": "PCM_16", "float": "FLOAT"}


@dataclass(frozen=True)
class EvalReference:
    """A clean speech image that ``vbeam beamform --eval`` scores beams against."""

    stream: str  # the field of streams.truth
    description: str


EVAL_REFERENCES = {
    "direct": EvalReference("clean_direct", "the direct-path speech image at the reference mic "
                            "(truth/clean_direct.wav: the direct sound alone, no reflection)"),
    "early": EvalReference("clean_early", "the early speech image at the reference mic (truth/clean_early.wav: "
                           "direct path + first 50 ms of the room response, the reference mic's own early "
                           "reflections included, which favours that raw channel over a beam)"),
    "reverberant": EvalReference("clean", "the REVERBERANT speech image at the reference mic (truth/clean.wav: "
                                 "full room response; beams that change the reverberation score low)"),
}
#: Scored against when --eval-ref is not given (those the take has; else its reverberant image).
DEFAULT_EVAL_REFERENCES = ("direct", "early")
