import importlib.util
import sys
import tempfile

import numpy as np
import pytest
import soundfile as sf

from vbcli.asr.decoders import DECODERS, DecoderSpec, check_decoder, decode_cuts, load_decoder
from vbcli.asr.evaluate import evaluate
from vbcli.asr.refs import Utterance
from vbcli.asr.segment import AudioSource, Cut, cut_by_energy
from vbcli.errors import DecoderError, UsageError


@pytest.fixture(scope="module")
def corpus_wav(corpus, tmp_path_factory):
    signal, rows = corpus
    path = tmp_path_factory.mktemp("wav") / "corpus.wav"
    sf.write(str(path), signal, 16000, subtype="PCM_16")
    refs = [Utterance(u, u.split("-")[0], t, s, e, "rec1") for u, t, s, e in rows]
    return path, refs


def test_registry_names():
    assert set(DECODERS) == {"pocketsphinx", "vosk", "faster-whisper", "command", "hyp"}
    assert not DECODERS["hyp"].needs_audio and DECODERS["pocketsphinx"].needs_audio


@pytest.mark.parametrize(("name", "package"), [("vosk", "vosk"), ("faster-whisper", "faster_whisper")])
def test_unavailable_decoders_say_so(name, package, tmp_path):
    if importlib.util.find_spec(package) is not None:
        with pytest.raises(DecoderError, match="model directory not found"):
            check_decoder(DecoderSpec(name, model=str(tmp_path / "none")))
        return
    with pytest.raises(DecoderError, match=f"needs the {name} package, which is not installed") as err:
        check_decoder(DecoderSpec(name, model=str(tmp_path)))
    assert "never downloads" in str(err.value)


def test_missing_model_files(tmp_path):
    with pytest.raises(DecoderError, match="acoustic model directory not found"):
        check_decoder(DecoderSpec(hmm=str(tmp_path / "nope")))
    with pytest.raises(DecoderError, match="lm file not found"):
        check_decoder(DecoderSpec(lm=str(tmp_path / "x.lm")))
    with pytest.raises(UsageError, match="either --lm or --jsgf"):
        check_decoder(DecoderSpec(lm="a", jsgf="b"))
    with pytest.raises(UsageError, match=r"\{wav\}"):
        check_decoder(DecoderSpec("command", command="echo hi"))
    with pytest.raises(UsageError, match="--hyp FILE"):
        check_decoder(DecoderSpec("hyp"))


def test_command_decoder_gets_the_cut_at_16k(tmp_path):
    wav = tmp_path / "a.wav"
    sf.write(str(wav), np.zeros(48000), 48000, subtype="PCM_16")
    script = "import soundfile as s, sys; x, r = s.read(sys.argv[1]); print('got', len(x), 'at', r)"
    spec = DecoderSpec("command", command=f"{sys.executable} -c \"{script}\" {{wav}}")
    out = decode_cuts(spec, AudioSource(wav), [Cut("u", 0, 24000), Cut("v", 0, 4800)], jobs=1)
    assert out == ["got 8000 at 16000", "got 1600 at 16000"]
    failing = DecoderSpec("command", command=f"{sys.executable} -c \"import sys; sys.exit('boom')\" {{wav}}")
    with pytest.raises(DecoderError, match="exited with status 1: boom"):
        load_decoder(failing).decode(np.zeros(160, np.int16))


@pytest.mark.parametrize("jobs", [1, 2])
def test_command_decoder_leaves_no_temporary_folder(tmp_path, monkeypatch, jobs):
    temp = tmp_path / "tmp"
    temp.mkdir()
    monkeypatch.setenv("TMPDIR", str(temp))  # the workers of jobs=2 (forked or spawned) look here too
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    wav = tmp_path / "a.wav"
    sf.write(str(wav), np.zeros(16000), 16000, subtype="PCM_16")
    # the program also leaves a file beside the WAV: the folder goes all the same
    spec = DecoderSpec("command", command="sh -c 'touch \"$0.txt\"; ls \"$(dirname \"$0\")\"' {wav}")
    out = decode_cuts(spec, AudioSource(wav), [Cut("u", 0, 8000), Cut("v", 8000, 16000)], jobs=jobs)
    assert out == ["utt.wav utt.wav.txt"] * 2
    assert list(temp.iterdir()) == []
    failing = DecoderSpec("command", command="sh -c 'exit 3' {wav}")
    with pytest.raises(DecoderError, match="exited with status 3"):
        decode_cuts(failing, AudioSource(wav), [Cut("u", 0, 8000)], jobs=1)
    assert list(temp.iterdir()) == []


def test_pocketsphinx_decodes_flite_speech(corpus_wav):
    path, refs = corpus_wav
    ev = evaluate(refs, DecoderSpec(), AudioSource(path), collar_s=0.1, jobs=1)
    assert ev.reliable and ev.segmentation == "segments"
    assert ev.score.totals.n == 32
    assert ev.score.totals.wer_percent <= 25.0, [u.hyp for u in ev.score.utterances]
    assert ev.ci.low <= ev.score.totals.wer_percent <= ev.ci.high


def test_parallel_decoding_gives_the_same_transcripts(corpus_wav):
    path, refs = corpus_wav
    source = AudioSource(path)
    cuts = [Cut(u.id, int(u.start_s * 16000), int(u.end_s * 16000)) for u in refs]
    one = decode_cuts(DecoderSpec(), source, cuts, jobs=1)
    two = decode_cuts(DecoderSpec(), source, cuts, jobs=2)
    backwards = decode_cuts(DecoderSpec(), source, cuts[::-1], jobs=1)[::-1]
    assert one == two == backwards and all(one)


def test_energy_segmentation_finds_the_sentences(corpus_wav):
    path, refs = corpus_wav
    untimed = [Utterance(u.id, u.spk, u.text) for u in refs]
    cuts = cut_by_energy(AudioSource(path), untimed, collar_s=0.0)
    for cut, ref in zip(cuts, refs, strict=True):
        assert abs(cut.start / 16000 - ref.start_s) < 0.15
        assert abs(cut.stop / 16000 - ref.end_s) < 0.15
    script = "print('the')"
    spec = DecoderSpec("command", command=f"{sys.executable} -c \"{script}\" {{wav}}")
    ev = evaluate(untimed, spec, AudioSource(path), jobs=1)
    assert not ev.reliable and ev.segmentation == "energy"
    assert ev.score.utterances[0].start_s is not None
