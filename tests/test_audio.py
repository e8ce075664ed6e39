from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from vbcli.audio import iter_blocks, resample, write_audio


def test_resample_keeps_a_tone_and_the_duration() -> None:
    t = np.arange(48000) / 48000
    tone = np.sin(2 * np.pi * 1000 * t)
    out = resample(np.stack([tone, 0.5 * tone]), 48000, 16000)
    assert out.shape == (2, 16000)
    expected = np.sin(2 * np.pi * 1000 * np.arange(16000) / 16000)
    middle = slice(1000, 15000)
    assert np.max(np.abs(out[0, middle] - expected[middle])) < 1e-2
    assert np.allclose(out[1], 0.5 * out[0])


def test_resample_same_rate_is_identity() -> None:
    x = np.random.default_rng(0).standard_normal(100)
    assert np.array_equal(resample(x, 16000, 16000), x)


@pytest.mark.parametrize("overlap", [0, 100])
def test_iter_blocks_matches_soundfile_on_a_wav(tmp_path: Path, overlap: int) -> None:
    x = np.random.default_rng(1).integers(-30000, 30000, (2, 2500)).astype(np.int16)
    write_audio(tmp_path / "a.wav", x, 16000)
    ours = list(iter_blocks(tmp_path / "a.wav", 1000, overlap, dtype="int16"))
    with sf.SoundFile(str(tmp_path / "a.wav")) as handle:
        theirs = [b.T for b in handle.blocks(1000, overlap, dtype="int16", always_2d=True)]
    assert [b.shape for b in ours] == [b.shape for b in theirs]
    assert all(np.array_equal(a, b) for a, b in zip(ours, theirs, strict=True))


def test_iter_blocks_reads_what_the_decoder_returns(tmp_path: Path) -> None:
    """An MP3 without a Xing header: its stated length is a guess; the blocks hold the decoded samples only."""
    from tests.bag.bagmaker import mp3_frames

    rng = np.random.default_rng(2)
    pcm = np.zeros((44100 * 3, 2), np.int16)
    pcm[44100:44100 * 2] = (3000 * rng.standard_normal((44100, 2))).astype(np.int16)
    frames = mp3_frames(pcm, 44100)
    (tmp_path / "a.mp3").write_bytes(b"".join(frames))
    with sf.SoundFile(str(tmp_path / "a.mp3")) as handle:
        assert handle.frames > len(frames) * 1152  # the estimate from the (quiet) first frame's bitrate
    blocks = list(iter_blocks(tmp_path / "a.mp3", 1 << 15, dtype="int16"))
    got = np.concatenate(blocks, axis=1)
    assert got.shape == (2, len(frames) * 1152)
    whole, _ = sf.read(str(tmp_path / "a.mp3"), dtype="int16", always_2d=True)  # sf.read cuts at the decoded end
    assert np.array_equal(got.T, whole)
