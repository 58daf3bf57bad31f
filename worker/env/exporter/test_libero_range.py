"""The study's range band as libero_range.py computes it for the parity test."""
import numpy as np

from libero_range import band


def test_band_is_centred_on_the_position_with_half_width_half_span_times_ratio() -> None:
    assert np.allclose(band(np.array([-2.0, 2.0]), 0.5, 0.05), [0.4, 0.6])


def test_band_is_clipped_to_the_original_limits() -> None:
    assert np.allclose(band(np.array([-1.0, 1.0]), 0.99, 0.1), [0.89, 1.0])
    assert np.allclose(band(np.array([-1.0, 1.0]), -1.0, 0.1), [-1.0, -0.9])


def test_ratio_one_around_the_middle_keeps_the_range() -> None:
    assert np.allclose(band(np.array([-3.0, 1.0]), -1.0, 1.0), [-3.0, 1.0])
