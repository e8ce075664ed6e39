"""``vbeam extract``: ROS bags (ROS 1, ROS 2 sqlite3/mcap) or plain recordings -> a take."""

from __future__ import annotations

import json
from pathlib import Path

import click

from vbcli.bag.formats import MAX_RATE, SAMPLE_FORMATS
from vbcli.commands.options import (
    common_options,
    finite,
    guard_outputs,
    jobs_option,
    overwrite_option,
    progress,
)
from vbcli.errors import UsageError

AUDIO_SUFFIXES = (".wav", ".flac", ".ogg", ".mp3", ".aif", ".aiff")
PATH = click.Path(path_type=Path)


class AutoOrSamples(click.ParamType):
    """'auto' (None) or a whole number of samples >= 0."""

    name = "auto|SAMPLES"

    def convert(self, value: object, param: click.Parameter | None, ctx: click.Context | None) -> int | None:
        if value is None or isinstance(value, int):
            return value
        text = str(value).strip().lower()
        if text == "auto":
            return None
        if text.isdigit():
            return int(text)
        self.fail(f"{value!r} is not 'auto' or a whole number of samples (0 or more)", param, ctx)


@click.command("extract")
@click.argument("inputs", nargs=-1, required=True, type=PATH)
@click.option("-o", "--output", type=PATH, help="The take directory to create.")
@click.option("--list", "list_only", is_flag=True, help="Only list the bag's topics, types, counts, rates.")
@click.option("--json", "as_json", is_flag=True, help="With --list: print JSON.")
@click.option("--audio-topic", help="Audio topic, or a glob for one topic per channel ('audio/channel*'); "
              "'none' skips audio.")
@click.option("--audio-info-topic", help="AudioInfo topic (default: the one beside the audio topic).")
@click.option("--image-topic", help="Image or CompressedImage topic; 'none' skips frames.")
@click.option("--camera-info-topic", help="CameraInfo topic; 'none' skips intrinsics.")
@click.option("--joint-topic", help="JointState topic (default /joint_states); 'none' skips joints.")
@click.option("--tf-topic", help="TF topic for the base pose (odom -> base_link; default /tf).")
@click.option("--joints", help="Joints to keep, comma-separated, or 'all' [default: head_pan_joint,"
              "head_tilt_joint when present, else all].")
@click.option("--start", "start_s", type=finite(), help="Start, seconds from the bag's start.")
@click.option("--end", "end_s", type=finite(), help="End, seconds from the bag's start.")
@click.option("--audio-format", type=click.Choice(sorted(SAMPLE_FORMATS) + ["mp3"], case_sensitive=False),
              help="Sample format when the bag has no AudioInfo (or to override it).")
@click.option("--channels", type=click.IntRange(min=1), help="Audio channels (no AudioInfo).")
@click.option("--rate", type=click.IntRange(min=1, max=MAX_RATE), help="Audio sample rate in Hz (no AudioInfo, "
              "or to override it); refused when the stamps imply a rate more than 10 % off.")
@click.option("--mp3-delay", type=AutoOrSamples(), default="auto", show_default=True,
              help="MP3 codec delay (encoder + decoder) removed from the audio's start, samples; auto: the "
              "stream's LAME tag, else LAME's standard 576 + 529 = 1105 (0 keeps the decoder's output).")
@click.option("--audio-stamp", type=click.Choice(["first", "end"]), default="first", show_default=True,
              help="Which sample an audio chunk's stamp marks: its first, or the end of the chunk.")
@click.option("--stamps", type=click.Choice(["auto", "header", "receive"]), default="auto", show_default=True,
              help="Header stamps (auto: where the message has a header) or bag receive times.")
@click.option("--gap-tolerance", "gap_tolerance_ms", type=finite(min=0),
              help="Stamp jitter ignored before a gap/overlap is declared, ms [default: half a chunk].")
@click.option("--clock", type=click.Choice(["stamps", "samples"]), default="stamps", show_default=True,
              help="What places the audio chunks: their stamps (gaps zero-filled, overlaps trimmed), or the "
              "sample count alone (samples: the first stamp is sample 0, no gaps; for recorders that stamp "
              "chunks in bursts).")
@click.option("--every", type=click.IntRange(min=1), default=1, show_default=True, help="Keep every Nth frame.")
@click.option("--max-fps", type=finite(min=0, min_open=True), help="Keep at most this many frames/s.")
@click.option("--geometry", help="Array geometry: a preset (kinect) or a JSON file [default: kinect for "
              "4-channel audio].")
@click.option("--channel-order", help="Which geometry channel each recorded channel is, 1-based (4,3,2,1).")
@click.option("--refs", type=PATH, help="References: a Kaldi dir (text, segments, utt2spk) or an STM file.")
@click.option("--truth", type=PATH, help="Ground-truth dir (truth_aoi.csv, positions.csv, clean*.wav, scene.json).")
@click.option("--allow-truncated", is_flag=True,
              help="Accept the readable part of a truncated or damaged bag (exit 0).")
@click.option("--source-hash", type=click.Choice(["fingerprint", "full"]), default="fingerprint", show_default=True,
              help="How take.json identifies the input files: a fingerprint (size + 4 MiB of sampled blocks, "
              "SHA-256) or also the SHA-256 of every byte (reads the whole bag a second time).")
@click.option("--frames", "frames_dir", type=PATH,
              help="Plain recording: a folder of images (any format OpenCV reads, told apart by content).")
@click.option("--video", type=PATH, help="Plain recording: a video file (stamped by its own timestamps).")
@click.option("--fps", type=finite(min=0, min_open=True),
              help="Plain recording: frame rate; frame i at --start-ns + i/fps.")
@click.option("--start-ns", type=int, default=0, show_default=True,
              help="Plain recording: ROS time (ns) of the first audio sample.")
@jobs_option(0)
@overwrite_option
@common_options
def command(inputs: tuple[Path, ...], output: Path | None, list_only: bool, as_json: bool,
            audio_topic: str | None, audio_info_topic: str | None, image_topic: str | None,
            camera_info_topic: str | None, joint_topic: str | None, tf_topic: str | None, joints: str | None,
            start_s: float | None, end_s: float | None, audio_format: str | None, channels: int | None,
            rate: int | None, mp3_delay: int | None, audio_stamp: str, stamps: str, gap_tolerance_ms: float | None,
            clock: str, every: int,
            max_fps: float | None, geometry: str | None, channel_order: str | None, refs: Path | None,
            truth: Path | None, allow_truncated: bool, frames_dir: Path | None, video: Path | None,
            fps: float | None, start_ns: int, source_hash: str, jobs: int, overwrite: bool) -> None:
    """Extract audio, frames, intrinsics, joints, references and truth into a take.

    INPUTS are one ROS 2 bag (directory), one or more ROS 1 .bag files, or a
    plain recording: one audio file (.wav/.flac/...), on its own or with
    its frames (--frames DIR or --video FILE), references (--refs) and
    truth (--truth).

    \b
    Timing: the audio follows its sample clock.  A chunk stamped later than
    the samples so far by more than the tolerance (half a chunk; at least
    50 ms with receive times), and whose successor confirms it, is
    preceded by zeros (a gap); one stamped earlier is trimmed (an overlap);
    both are listed in take.json.  --clock samples trusts the sample count
    instead (the first stamp is sample 0; no gaps, no overlaps): for
    recorders that stamp chunks in bursts.  MP3 audio loses its codec delay (the
    LAME tag's, else LAME's 1105 samples; --mp3-delay), so that sample 0
    is the first encoded sample.  Audio
    stamps that go backwards are an error.  Frames, joints and the base
    pose keep their own stamps.  References and truth found beside a
    simulator bag (BAG.truth/) are brought in and cut with --start/--end.
    A truncated or corrupt bag: the readable part is extracted, the stop
    (and any damage skipped) is reported and the exit status is 1 unless
    --allow-truncated; a message that cannot be decoded, or the messages of
    a damaged chunk, are left out and listed (take.json source.skipped).  A ROS 1 bag without its index and an MCAP without
    its summary are scanned; a ROS 2 sqlite3 bag without metadata.yaml (a
    killed recorder) is read from its .db3 and .db3-wal, past damaged pages.
    --jobs: processes that hash and write the frames (the take does not
    depend on it).

    Refused (exit 1): a rate (AudioInfo, --rate) more than 10 % off the one
    the stamps imply (the message names it); an AudioInfo whose format,
    channels or rate change within the span (extract the parts before and
    after separately with --end/--start); float samples that are NaN or
    infinite (the data is not in that --audio-format).
    """
    from vbcli.bag.extract import (
        ExtractOptions,
        describe_skipped,
        extract_bag,
        format_listing,
        list_bag,
    )
    from vbcli.bag.recording import RecordingOptions, extract_recording
    from vbcli.take import Take
    from vbcli.takecheck import describe_take, format_description

    plain = inputs[0].suffix.lower() in AUDIO_SUFFIXES
    if list_only:
        if plain:
            raise UsageError(f"--list reads bags; {inputs[0]} is an audio file")
        info = list_bag(inputs)
        click.echo(json.dumps(info, indent=2) if as_json else format_listing(info))
        return
    if output is None:
        raise UsageError("give the take to create with -o TAKE (or --list to look into the bag)")
    guard_outputs([*inputs, refs, truth, frames_dir, video], [output])
    bar = progress("extract", "s")
    try:
        if plain:
            if len(inputs) > 1:
                raise UsageError("a plain recording is one audio file")
            result = extract_recording(
                inputs[0], output,
                RecordingOptions(geometry=geometry, channel_order=channel_order, frames_dir=frames_dir,
                                 video=video, fps=fps, start_ns=start_ns, every=every, max_fps=max_fps,
                                 refs=refs, truth=truth,
                                 source_hash=source_hash),  # type: ignore[arg-type]
                overwrite=overwrite, progress=bar,
            )
        else:
            if frames_dir or video:
                raise UsageError("--frames/--video are for plain recordings; a bag's frames come from "
                                 "--image-topic")
            opts = ExtractOptions(
                audio_topic=audio_topic, audio_info_topic=audio_info_topic, image_topic=image_topic,
                camera_info_topic=camera_info_topic, joint_topic=joint_topic, tf_topic=tf_topic, joints=joints,
                start_s=start_s, end_s=end_s, audio_format=audio_format, channels=channels, rate=rate,
                mp3_delay=mp3_delay,
                audio_stamp=audio_stamp,  # type: ignore[arg-type]
                stamps=stamps,  # type: ignore[arg-type]
                clock=clock,  # type: ignore[arg-type]
                gap_tolerance_ms=gap_tolerance_ms, every=every, max_fps=max_fps, geometry=geometry,
                channel_order=channel_order, refs=refs, truth=truth, allow_truncated=allow_truncated,
                source_hash=source_hash,  # type: ignore[arg-type]
            )
            result = extract_bag(inputs, output, opts, overwrite=overwrite, progress=bar, jobs=jobs)
    finally:
        bar.close()
    if result.stopped:
        click.echo(f"warning: {result.stopped.describe()}", err=True)
    if result.manifest.source.skipped:
        click.echo(f"warning: {describe_skipped(result.manifest.source.skipped)}", err=True)
    click.echo(format_description(describe_take(Take.open(result.path))))
