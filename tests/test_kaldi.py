"""vbcli.kaldi: the Kaldi ``segments`` and STM readers' checks of start and end."""

from __future__ import annotations

from pathlib import Path

import pytest

from vbcli.errors import TakeError
from vbcli.kaldi import read_segments, read_stm


@pytest.mark.parametrize("end", ["inf", "1e309", "nan"])
def test_a_segment_or_stm_line_must_end_at_a_finite_time(tmp_path: Path, end: str) -> None:
    segments = tmp_path / "segments"
    segments.write_text(f"a-1 rec 0.10 0.90\na-2 rec 1.00 {end}\n")
    with pytest.raises(TakeError, match=r"segments: line 2: need 0 <= start < end \(finite\), found 1.0 "):
        read_segments(segments)
    stm = tmp_path / "refs.stm"
    stm.write_text(f";; one recording\nrec 1 ann 0.10 0.90 hello\nrec 1 ann 1.00 {end} go left\n")
    with pytest.raises(TakeError, match=r"refs.stm: line 3: need 0 <= start < end \(finite\)"):
        read_stm(stm)


def test_finite_segments_are_read_in_seconds(tmp_path: Path) -> None:
    stm = tmp_path / "refs.stm"
    stm.write_text("rec 1 ann 0.10 0.90 hello\nrec 1 ann 1.00 1.80 go left\n")
    assert read_stm(stm).segments == {"ann-rec-0000010": ("rec", 0.1, 0.9), "ann-rec-0000100": ("rec", 1.0, 1.8)}
