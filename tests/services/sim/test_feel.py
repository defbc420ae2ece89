"""How the simulated ground feels, measured as ``rca sim --calibrate`` does: the orderings and
ranges of docs/terrain-feel.md."""

from __future__ import annotations

import pytest

from services.sim.calibrate import STRIPS, calibrate, exponents
from services.sim.core import Chassis
from shared.config import load_config


@pytest.fixture(scope="module")
def feel():
    feels = calibrate(load_config(env={}))
    return {(f.ground, f.speed_cmd): f for f in feels}, exponents(feels)


def at(feel, ground: str, speed: float = 1.0):
    return feel[0][(next(g for g, _ in STRIPS if g.startswith(ground)), speed)]


def test_the_frame_resonates_near_8_hz():
    assert Chassis().heave_hz() == pytest.approx(8.1, abs=0.5)     # VanSickle et al. 2001


def test_asphalt_is_in_the_published_range(feel):
    assert 0.1 <= at(feel, "asphalt").wk_rms_az <= 0.6


def test_pavers_ride_worse_as_they_wear(feel):
    asphalt, new, worn = (at(feel, g).wk_rms_az for g in ("asphalt", "pavers, wear 0.1",
                                                          "pavers, wear 0.9"))
    assert asphalt < new < worn


def test_tactile_domes_shake_a_castor_at_the_dome_passing_frequency(feel):
    tactile, new = at(feel, "tactile"), at(feel, "pavers, wear 0.1")
    assert tactile.wk_rms_az >= 2 * new.wk_rms_az
    assert 16.0 <= tactile.dominant_hz <= 24.0          # 50 mm spacing at 1 m/s: 20 Hz


def test_a_lawn_rides_rougher_than_asphalt_and_shrubs_rougher_still(feel):
    asphalt, lawn, shrubs = at(feel, "asphalt"), at(feel, "lawn"), at(feel, "shrubs")
    assert lawn.wk_rms_az >= 1.5 * asphalt.wk_rms_az
    rates = lambda f: f.rms_roll_rate + f.rms_pitch_rate  # noqa: E731
    assert rates(lawn) >= 1.5 * rates(asphalt)
    assert shrubs.wk_rms_az >= lawn.wk_rms_az
    assert shrubs.speed < 0.7 * lawn.speed               # tall vegetation holds the chair back


def test_coarse_gravel_shakes_more_than_fine(feel):
    assert at(feel, "gravel 1.5").wk_rms_az < at(feel, "gravel 4.5").wk_rms_az


def test_vibration_grows_with_speed_on_random_ground(feel):
    """The dome passing frequency of tactile paving at 0.5 m/s (10 Hz) sits on the frame's
    resonance, so tactile is left out; shrubs hold the chair below 0.5 m/s either way."""
    n = feel[1]
    for ground in ("asphalt", "pavers, wear 0.1", "pavers, wear 0.9", "lawn, 6 cm",
                   "gravel 1.5 cm", "gravel 4.5 cm"):
        assert n[ground] > 0.3, (ground, n[ground])
