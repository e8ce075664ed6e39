from __future__ import annotations

import numpy as np
import pytest

from vbcli.sim.noise import FS, RestaurantNoise, RobotNoise


def _restaurant(seed: int = 1) -> RestaurantNoise:
    rng = np.random.default_rng(0)
    voices = [rng.standard_normal(FS) * np.hanning(FS) for _ in range(4)]
    return RestaurantNoise(np.random.default_rng(seed), voices, 30.0)


def test_restaurant_noise_is_stateless_and_seeded() -> None:
    noise = _restaurant()
    whole = noise.render(0, 20 * FS)
    blocks = np.concatenate([noise.render(s, 4096) for s in range(0, 20 * FS, 4096)])[: 20 * FS]
    assert np.array_equal(whole, blocks)
    assert np.array_equal(_restaurant().render(5000, 3000), noise.render(5000, 3000))
    assert not np.allclose(_restaurant(2).render(0, 3000), whole[:3000])


def test_restaurant_noise_is_non_stationary_with_transients() -> None:
    x = _restaurant().render(0, 30 * FS)
    frames = x[: 30 * FS // 320 * 320].reshape(-1, 320)
    level = 10 * np.log10(np.mean(frames**2, axis=1))
    assert np.ptp(np.percentile(level, [5, 95])) > 4.0  # level varies by several dB
    hi = np.abs(np.fft.rfft(x))[np.fft.rfftfreq(len(x), 1 / FS) > 2000]
    assert np.sum(hi**2) > 0.02 * np.sum(np.abs(np.fft.rfft(x)) ** 2)  # clinks put energy above 2 kHz


def test_robot_whine_follows_the_base_speed() -> None:
    robot = RobotNoise(np.random.default_rng(0), vmax=0.45, pan_rate_max=1.0, fan_gain=0.0, motion_gain=1.0)
    n = FS
    still = robot.render(np.zeros(n), np.zeros(n))
    moving = robot.render(np.full(n, 0.45), np.zeros(n))
    assert np.mean(still**2) == pytest.approx(0.0)
    spec = np.abs(np.fft.rfft(moving))
    f = np.fft.rfftfreq(n, 1 / FS)
    band = (f > 600) & (f < 5000)
    assert f[band][np.argmax(spec[band])] == pytest.approx(220 + 1100, abs=3)
    assert np.mean(moving**2) == pytest.approx(1.0, rel=0.35)  # unit RMS at vmax by construction


def test_robot_fans_always_on() -> None:
    robot = RobotNoise(np.random.default_rng(0), vmax=0.45, pan_rate_max=1.0, fan_gain=1.0, motion_gain=0.0)
    x = robot.render(np.zeros(FS), np.zeros(FS))
    assert np.mean(x**2) == pytest.approx(1.0, rel=0.2)
