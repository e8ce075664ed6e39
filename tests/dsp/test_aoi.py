import numpy as np
import pytest

from vbcli.dsp.aoi import AoiTrack, LostPolicy
from vbcli.errors import BeamformError
from vbcli.geometry import KINECT, planar_delays

BASE = 1_700_000_000_000_000_000
FS = 16000


def table(stamps_s, aoi, states):
    n = len(stamps_s)
    return {
        "stamp_ns": np.array([BASE + int(round(t * 1e9)) for t in stamps_s], dtype=np.int64),
        "aoi_deg": np.array(aoi, dtype=float),
        "confidence": np.ones(n),
        "state": np.array(states, dtype=object),
    }


def test_stamps_become_sample_positions_and_angles_interpolate():
    tr = AoiTrack.from_table(table([0.0, 1.0], [0.0, 20.0], ["tracked"] * 2), BASE, FS)
    assert tr.positions.tolist() == [0.0, 16000.0]
    assert tr.at(np.array([0, 4000, 16000, 40000])).tolist() == [0.0, 5.0, 20.0, 20.0]


def test_lost_rows_hold_the_last_angle():
    tr = AoiTrack.from_table(
        table([0.0, 1.0, 2.0, 3.0], [10.0, np.nan, np.nan, 30.0], ["tracked", "lost", "lost", "tracked"]),
        BASE, FS)
    got = tr.at(np.array([0.5, 1.5, 2.9, 3.0]) * FS)
    assert got.tolist() == pytest.approx([10.0, 10.0, 10.0, 30.0])


def test_blend_fallback_goes_to_the_mra_after_the_timeout():
    pol = LostPolicy(fallback="blend", timeout_s=1.0, blend_s=0.5)
    tr = AoiTrack.from_table(
        table([0.0, 1.0, 5.0], [40.0, np.nan, 40.0], ["tracked", "lost", "tracked"]), BASE, FS, pol)
    got = tr.at(np.array([1.5, 2.0, 2.25, 2.5, 4.0]) * FS)
    assert got.tolist() == pytest.approx([40.0, 40.0, 20.0, 0.0, 0.0])


def test_delays_fn_gives_planar_delays_in_samples():
    tr = AoiTrack.constant(25.0, FS)
    d = tr.delays_fn(KINECT)(np.array([0, 100]))
    assert d.shape == (2, 4)
    assert np.allclose(d[1], planar_delays(KINECT, 25.0) * FS)


@pytest.mark.parametrize(
    "aoi,states,message",
    [
        ([10.0, 95.0], ["tracked", "tracked"], "outside -90..+90"),
        ([10.0, np.nan], ["tracked", "coasting"], "NaN AOI"),
        ([np.nan, np.nan], ["lost", "lost"], "lost the target in every row"),
        ([1.0, 2.0], ["tracked", "gone"], "is not tracked, coasting or lost"),
    ],
)
def test_bad_timelines_are_refused(aoi, states, message):
    with pytest.raises(BeamformError) as err:
        AoiTrack.from_table(table([0.0, 1.0], aoi, states), BASE, FS)
    assert message in str(err.value)


@pytest.mark.parametrize(
    "aoi,states,confidence,message",
    [
        ([10.0, np.inf], ["tracked", "lost"], [1.0, 0.0], "line 3: aoi_deg is inf, not an angle"),
        ([-np.inf, 10.0], ["tracked", "tracked"], [1.0, 1.0], "line 2: aoi_deg is -inf"),
        ([10.0, 11.0], ["tracked", "tracked"], [0.5, 1.5], "line 3: confidence 1.5 is outside 0..1"),
        ([10.0, 11.0], ["tracked", "tracked"], [-0.1, 1.0], "line 2: confidence -0.1 is outside 0..1"),
        ([10.0, 11.0], ["tracked", "tracked"], [np.inf, 1.0], "line 2: confidence inf is outside 0..1"),
    ],
)
def test_non_finite_angles_and_confidences_outside_0_1_are_refused(aoi, states, confidence, message):
    tab = table([0.0, 1.0], aoi, states)
    tab["confidence"] = np.array(confidence)
    with pytest.raises(BeamformError) as err:
        AoiTrack.from_table(tab, BASE, FS)
    assert message in str(err.value)


def test_a_blank_confidence_is_not_checked():
    tab = table([0.0, 1.0], [10.0, 11.0], ["tracked"] * 2)
    tab["confidence"] = np.array([np.nan, 1.0])
    assert AoiTrack.from_table(tab, BASE, FS).usable.all()
