"""``vbeam live --record DIR``: what the node heard and published, as a take.

While the node runs, every input message is written as received (its bytes,
at its receive time) to a ROS 1 bag, and the beam to a WAV file, beside
``DIR`` under a temporary name: memory stays flat.  At the end the bag is
extracted into the take ``DIR`` by ``vbeam extract``'s code (so the take is
what ``extract`` makes of the same messages), the bag is kept as
``DIR.bag``, and the live AOI timeline (``aoi.csv``) and the beam
(``beams/live-<method>.wav`` with its sidecar) are registered in the take:
``vbeam score DIR --beam live-<method>`` scores it (with ``--refs`` given
to a later ``vbeam extract DIR.bag`` when there are references), and
``vbeam beamform DIR`` runs any offline method on the same audio.
"""

from __future__ import annotations

import logging
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import soundfile as sf
from rosbags.rosbag1 import Writer

from vbcli.bag.extract import ExtractOptions, extract_bag
from vbcli.dsp.methods import BeamOutput
from vbcli.errors import OutputExistsError
from vbcli.fsio import atomic_open
from vbcli.live import messages as m
from vbcli.live.node import Topics
from vbcli.live.session import Counters, LiveSession
from vbcli.take import (
    AOI_FILE,
    BEAMS_DIR,
    TABLES,
    BeamStream,
    TableStream,
    Take,
    file_ref,
    provenance,
    write_table,
)

LOG = logging.getLogger("vbcli.live")


class Recorder:
    def __init__(self, directory: str | os.PathLike[str], overwrite: bool, session: LiveSession, topics: Topics) -> None:
        self.path = Path(directory)
        self.bag_path = self.path.with_name(self.path.name + ".bag")
        for p in (self.path, self.bag_path):
            if p.exists() and not overwrite:
                raise OutputExistsError(p)
        self.overwrite = overwrite
        self.session = session
        self.config = session.config
        self.topics = topics
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.partial-", dir=self.path.parent))
        self.writer = Writer(self.tmp / "input.bag")
        self.writer.open()
        self._conns: dict[str, Any] = {}
        self._wav: sf.SoundFile | None = None
        self.rows: list[m.AoiRow] = []
        self.beam_samples = 0
        self.beam_rate: int | None = None
        self.beam_start_ns: int | None = None

    def message(self, topic: str, msgtype: str, receive_ns: int, raw: bytes) -> None:
        conn = self._conns.get(topic)
        if conn is None:
            conn = self.writer.add_connection(topic, m.store_name(msgtype), typestore=m._store())
            self._conns[topic] = conn
        self.writer.write(conn, int(receive_ns), bytes(raw))

    def aoi(self, row: m.AoiRow) -> None:
        self.rows.append(row)

    def beam(self, stamp_ns: int, pcm: np.ndarray, rate: int) -> None:
        """A block of the beam as published: 16-bit mono ``pcm`` at ``rate`` Hz from ``stamp_ns``."""
        if self._wav is None:
            self._wav = sf.SoundFile(str(self.tmp / "beam.wav"), "w", samplerate=rate, channels=1,
                                     subtype="PCM_16")
            self.beam_rate, self.beam_start_ns = rate, stamp_ns
        self._wav.write(pcm)
        self.beam_samples += pcm.size

    def abandon(self) -> None:
        try:
            self.writer.close()
        finally:
            if self._wav is not None:
                self._wav.close()
            shutil.rmtree(self.tmp, ignore_errors=True)

    def finish(self, counters: Counters) -> Path:
        """Extract the bag into the take, add the live AOI and beam; returns the take's path."""
        self.writer.close()
        if self._wav is not None:
            self._wav.close()
        t = self.topics
        opts = ExtractOptions(audio_topic=t.audio, audio_info_topic=t.audio_info or None,
                              image_topic=t.image or "none", camera_info_topic=t.camera_info or "none",
                              joint_topic=t.joints or "none",
                              tf_topic=t.tf if t.tf and t.tf in self._conns else "none",
                              clock=self.session.clock.clock if self.session.clock is not None else "stamps")
        try:
            extract_bag([self.tmp / "input.bag"], self.path, opts, overwrite=self.overwrite,
                        argv_params={"recorded_by": "vbeam live"})
            take = Take.open(self.path)
            self._add_aoi(take)
            self._add_beam(take, counters)
            if self.bag_path.exists() and self.overwrite:
                self.bag_path.unlink()
            os.replace(self.tmp / "input.bag", self.bag_path)
        finally:
            shutil.rmtree(self.tmp, ignore_errors=True)
        return self.path

    def _add_aoi(self, take: Take) -> None:
        if not self.rows:
            return
        cols: dict[str, Any] = {
            "stamp_ns": np.array([r.stamp_ns for r in self.rows], dtype=np.int64),
            "aoi_deg": np.array([r.degrees for r in self.rows]),
            "confidence": np.array([r.confidence for r in self.rows]),
            "state": np.array([r.state for r in self.rows], dtype=object),
        }
        nan = np.full(len(self.rows), math.nan)
        cols.update(box_x_px=nan, box_y_px=nan, box_w_px=nan, box_h_px=nan)
        write_table(take.file(AOI_FILE), TABLES["aoi"], cols, overwrite=True)
        stream = TableStream(file=take.ref(AOI_FILE), table="aoi", rows=len(self.rows), columns=tuple(cols),
                             made_by="live")
        params = {"detector": self.config.detector, **dict(self.config.detector_options),
                  "lost_after_s": self.config.tracker.lost_after_s}
        take.update(lambda mf: mf.with_streams(aoi=stream), provenance("live", params))

    def _add_beam(self, take: Take, counters: Counters) -> None:
        if self._wav is None or self.beam_rate is None:
            return
        name = f"live-{self.config.method}"
        rel_wav, rel_json = f"{BEAMS_DIR}/{name}.wav", f"{BEAMS_DIR}/{name}.json"
        (take.path / BEAMS_DIR).mkdir(exist_ok=True)
        os.replace(self.tmp / "beam.wav", take.file(rel_wav))
        rate = self.beam_rate
        n_ch = self.config.geometry.n_mics
        params = {"method": self.config.method, **dict(self.config.method_options),
                  "lost": {"fallback": self.config.lost.fallback, "timeout_s": self.config.lost.timeout_s},
                  "max_wait_s": self.config.max_wait_s, **self.session.beam_choices()}
        out = BeamOutput(self.config.method, params, rate, self.beam_samples, np.array([0]),
                         np.zeros((1, n_ch)), np.full((1, n_ch), 1.0 / n_ch),
                         notes={"live": "computed by vbeam live as the audio came; the per-window steering is "
                                "not recorded (the take's aoi.csv is the timeline that steered it)",
                                "forced_frames": counters.forced_frames})
        with atomic_open(take.file(rel_json), "w", overwrite=True) as handle:
            out.write_sidecar(handle)  # type: ignore[arg-type]
        stream = BeamStream(method=self.config.method, audio=file_ref(take.path, rel_wav),
                            sidecar=file_ref(take.path, rel_json), sample_rate_hz=rate, samples=self.beam_samples,
                            sample_format="PCM_16", made_by="live")
        take.update(lambda mf: mf.with_streams(beams={**mf.streams.beams, name: stream}),
                    provenance("live", {"name": name, **params}))
