"""Fixtures of the asr tests: flite speech synthesised once per session."""

from __future__ import annotations

import pytest

from tests.asr.speech import FLITE, speech_corpus


@pytest.fixture(scope="session")
def corpus(tmp_path_factory):
    """(signal at 16 kHz, rows (utt, text, start_s, end_s)) of three flite sentences."""
    if FLITE is None:
        pytest.skip("flite is not installed (Debian package flite): no synthetic speech")
    return speech_corpus(tmp_path_factory.mktemp("flite"))
