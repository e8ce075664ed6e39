"""``vbeam live``: the ROS 1 node ``vbeam_live`` (track, steer the head, publish the beam as it happens)."""

from __future__ import annotations

import logging
from typing import Any

import click

from vbcli.commands._registry import given_options, registry_epilog, registry_options
from vbcli.commands.options import choice_of, common_options, finite, overwrite_option
from vbcli.dsp.beamformers import BEAMFORMERS
from vbcli.vision.detectors import DETECTORS

LOG = logging.getLogger("vbcli.live")
SAMPLE_FORMATS = ("S16LE", "S24LE", "S32LE", "F32LE", "F64LE")


@click.command("live", epilog=registry_epilog(DETECTORS, "Detectors"))
@click.option("-m", "--method", type=choice_of(BEAMFORMERS), default="ds-aoi", show_default=True,
              help="Beamformer, run block by block: ds-aoi, beamformit-aoi, mvdr-aoi or ds (beamformit-aoi with "
              "a fixed reference channel and gain, and 250-500 ms more latency; docs/live.md).")
@click.option("--window-ms", type=finite(min=0, min_open=True), default=None,
              help="ds, ds-aoi: steering update interval, ms [default: 50].")
@click.option("--angle", "angle_deg", type=finite(min=-90, max=90), default=None,
              help="ds: the fixed steering angle, deg from the MRA, + = left [default: 0].")
@click.option("--reference", type=click.IntRange(min=1), default=None, metavar="CH",
              help="beamformit-aoi: the reference channel, 1-based [default: the geometry's reference microphone].")
@click.option("--output-gain", type=finite(min=0, min_open=True), default=None,
              help="beamformit-aoi: the output gain, fixed [default: 1, the microphones' level].")
@click.option("--fractional", is_flag=True, default=False, help="beamformit-aoi: keep fractional AOI delays.")
@click.option("--config", type=click.Path(exists=True, dir_okay=False), default=None,
              help="beamformit-aoi: BeamformIt-style 'name = value' configuration file.")
@click.option("--kaldi", is_flag=True, default=False, help="beamformit-aoi: the AMI/Kaldi settings.")
@click.option("--lost", type=click.Choice(["hold", "blend"]), default="hold", show_default=True,
              help="Target lost: hold the last angle, or blend to 0 deg after --lost-timeout.")
@click.option("--lost-timeout", type=finite(min=0), default=2.0, show_default=True,
              help="Seconds lost before --lost blend starts.")
@click.option("--detector", type=choice_of(DETECTORS), default="sign", show_default=True,
              help="What to look for in the frames.")
@registry_options(DETECTORS)
@click.option("--lost-after", type=finite(min=0), default=1.0, show_default=True,
              help="Seconds of coasting without a detection before the target is lost.")
@click.option("--audio-topic", default="/kinect/audio", show_default=True,
              help="audio_common_msgs AudioData or AudioDataStamped topic.")
@click.option("--audio-info-topic", default="/kinect/audio_info", show_default=True,
              help="AudioInfo topic ('none': use --channels/--rate/--audio-format).")
@click.option("--image-topic", default="/head_mount_kinect/rgb/image_raw/compressed", show_default=True,
              help="CompressedImage or Image topic.")
@click.option("--camera-info-topic", default="/head_mount_kinect/rgb/camera_info", show_default=True,
              help="CameraInfo topic ('none': the Kinect RGB defaults).")
@click.option("--joint-topic", default="/joint_states", show_default=True, help="JointState topic (head pan).")
@click.option("--tf-topic", default="/tf", show_default=True,
              help="tf2_msgs/TFMessage topic, recorded with --record (the take's base pose); 'none': not recorded.")
@click.option("--audio-format", type=click.Choice(SAMPLE_FORMATS, case_sensitive=False), default=None,
              help="Sample format (without an AudioInfo; with one, it must agree).")
@click.option("--channels", type=click.IntRange(min=1), default=None, help="Audio channels (as --audio-format).")
@click.option("--rate", type=click.IntRange(min=1), default=None, help="Sample rate in Hz (as --audio-format).")
@click.option("--stamps", type=click.Choice(["header", "receive"]), default="header", show_default=True,
              help="Place AudioDataStamped chunks by their header stamps or by their receive times "
              "(AudioData has no header: always receive times).")
@click.option("--clock", type=click.Choice(["auto", "stamps", "samples"]), default="auto", show_default=True,
              help="Audio placed by its stamps (gaps zero-filled, overlaps trimmed) or by the sample count alone "
              "(auto: stamps for header stamps, the sample count for receive times).")
@click.option("--max-wait", "max_wait_s", type=finite(min=0), default=0.0, show_default=True,
              help="Seconds of audio the beam waits for the AOI of its frames before steering with what is known "
              "(the last angle, carried on at its rate); 1 waits for each frame's AOI: the offline beam exactly.")
@click.option("--servo", is_flag=True, help="Drive the head pan toward the target (JointTrajectory, head_pan_joint).")
@click.option("--head-topic", default="/head_traj_controller/command", show_default=True,
              help="With --servo: the head controller's JointTrajectory command topic.")
@click.option("--audio-out", type=click.Choice(["auto", "stamped", "plain"]), default="auto", show_default=True,
              help="~audio as AudioDataStamped or AudioData (auto: as the input).")
@click.option("--timeout", "timeout_s", type=finite(min=0, min_open=True), default=10.0, show_default=True,
              help="Seconds for the audio topic to appear and its first message to arrive.")
@click.option("--idle-exit", "idle_exit_s", type=finite(min=0, min_open=True), default=None,
              help="Stop when no audio has come for this many seconds (replays; default: run until Ctrl-C).")
@click.option("--record", "record_dir", type=click.Path(file_okay=False), default=None,
              help="Also write what was heard and published as a take in this directory (vbeam score it later).")
@overwrite_option
@common_options
def command(method: str, window_ms: float | None, angle_deg: float | None, reference: int | None,
            output_gain: float | None, fractional: bool, config: str | None, kaldi: bool, lost: str,
            lost_timeout: float,
            detector: str, lost_after: float, audio_topic: str, audio_info_topic: str, image_topic: str,
            camera_info_topic: str, joint_topic: str, tf_topic: str, audio_format: str | None, channels: int | None,
            rate: int | None, stamps: str, clock: str, max_wait_s: float, servo: bool, head_topic: str,
            audio_out: str, timeout_s: float, idle_exit_s: float | None, record_dir: str | None, overwrite: bool,
            **given: Any) -> None:
    """Run the node vbeam_live on ROS_MASTER_URI: track, beamform and publish as it happens.

    Publishes ~aoi (vbeam_msgs/AOI), ~audio (the beam) with a latched
    ~audio_info, and with --servo the head command.  Ctrl-C stops it (exit 0);
    SIGTERM too (exit 143).  docs/live.md.
    """
    from vbcli.live.record import Recorder
    from vbcli.live.ros import RosOptions, run_node
    from vbcli.live.session import LiveSession, live_config

    options = given_options(DETECTORS, given)
    given_method = {"window_ms": window_ms, "angle_deg": angle_deg, "reference": reference,
                    "output_gain": output_gain,
                    "fractional": fractional or None, "config": config, "kaldi": kaldi or None}
    method_options = {k: v for k, v in given_method.items() if v is not None}
    settings = live_config(method, method_options, detector, options, lost_after, lost, lost_timeout,
                         audio_format, channels, rate, stamps == "header", clock, max_wait_s, servo)
    topics = _topics(audio_topic, audio_info_topic, image_topic, camera_info_topic, joint_topic, tf_topic)
    session = LiveSession(settings, outputs=None)  # type: ignore[arg-type]  # the node sets its outputs
    recorder = Recorder(record_dir, overwrite, session, topics) if record_dir else None
    ros = RosOptions(topics, head_topic, None if audio_out == "auto" else audio_out == "stamped", timeout_s,
                     idle_exit_s)
    try:
        counters = run_node(session, ros, servo, recorder)
    except BaseException:
        if recorder is not None:
            recorder.abandon()
        raise
    click.echo(f"vbeam_live: {counters.describe(session.fmt.rate if session.fmt else None)}", err=True)
    if recorder is not None:
        take = recorder.finish(counters)
        click.echo(f"wrote {take}")


def _topics(audio: str, info: str, image: str, camera: str, joints: str, tf: str) -> Any:
    from vbcli.live.node import Topics

    none = {"none", ""}
    return Topics(audio, *("" if t in none else t for t in (info, image, camera, joints, tf)))
