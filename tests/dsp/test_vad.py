import numpy as np

from vbcli.dsp.vad import EnergyVad, VadConfig


def test_bursts_over_a_noise_floor_are_found_with_hangover():
    rate = 62.5  # frames per second (hop 256 at 16 kHz)
    rng = np.random.default_rng(8)
    energy = 1e-4 * (1 + 0.3 * rng.random(500))
    truth = np.zeros(500, bool)
    for a in (100, 300):
        truth[a : a + 60] = True
    energy[truth] *= 100  # +20 dB speech
    vad = EnergyVad(rate, VadConfig(hangover_s=0.2))
    got = np.concatenate([vad.update(energy[i : i + 37]) for i in range(0, 500, 37)])
    hang = int(round(0.2 * rate))
    assert got[truth].all()
    assert not got[:100].any()
    assert got[160 : 160 + hang].all() and not got[160 + hang + 1 : 300].any()
