"""The twin camera's optics helpers: sensor noise on every channel."""

import numpy as np
import pytest

from wiper_sim.sim.optics import add_sensor_noise


@pytest.mark.parametrize("shape", [(120, 160, 3), (120, 160)])
def test_sensor_noise_has_its_std_on_every_channel(shape):
    image = np.full(shape, 128, np.uint8)
    noisy = add_sensor_noise(image, 2.0, np.random.default_rng(0)).astype(float)
    stds = noisy.reshape(-1, shape[2] if len(shape) == 3 else 1).std(axis=0)
    np.testing.assert_allclose(stds, 2.0, rtol=0.05)
    np.testing.assert_allclose(noisy.mean(), 128.0, atol=0.1)


def test_sensor_noise_is_seeded_and_off_at_zero():
    image = np.full((60, 80, 3), 100, np.uint8)
    a = add_sensor_noise(image, 3.0, np.random.default_rng(5))
    b = add_sensor_noise(image, 3.0, np.random.default_rng(5))
    assert np.array_equal(a, b) and not np.array_equal(a, image)
    assert add_sensor_noise(image, 0.0, np.random.default_rng(5)) is image
