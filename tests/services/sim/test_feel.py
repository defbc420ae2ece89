"""How the simulated ground feels, measured as ``rca sim --calibrate`` does: the orderings and
ranges of docs/terrain-feel.md."""

from __future__ import annotations

import pytest

from services.sim.calibrate import (
    SERVED_FRAMES,
    STRIPS,
    WEAR_PAIRS,
    calibrate,
    exponents,
    measure_served,
    measure_threshold,
)
from services.sim.chassis import Chassis
from shared.config import load_config

# `make test` only; the fixture is 26 drives of 18-36 s of sim time (about 70 s here, more on a
# loaded machine), so its guard against a hang is longer than pytest's 180 s
pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]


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
    """At 1 m/s the drive tyres' contact patch (7 cm) spans more than a dome period (5 cm) and
    envelops it; the castors still ride the domes, at the passing frequency.  At 0.5 m/s the
    10 Hz dome line sits on the frame's resonance."""
    assert at(feel, "tactile").wk_rms_az > at(feel, "pavers, wear 0.1").wk_rms_az
    assert at(feel, "tactile", 0.5).wk_rms_az >= 2 * at(feel, "pavers, wear 0.1", 0.5).wk_rms_az
    assert 16.0 <= at(feel, "tactile").dominant_hz <= 24.0          # 50 mm spacing at 1 m/s


def test_a_lawn_rides_rougher_than_asphalt_and_shrubs_rougher_still(feel):
    asphalt, lawn, shrubs = at(feel, "asphalt"), at(feel, "lawn"), at(feel, "shrubs")
    assert lawn.wk_rms_az >= 1.5 * asphalt.wk_rms_az
    rates = lambda f: f.rms_roll_rate + f.rms_pitch_rate  # noqa: E731
    assert rates(lawn) >= 1.5 * rates(asphalt)
    # at the speed shrubs allow (they hold the chair below 0.5 m/s), against a lawn at 0.5
    assert shrubs.wk_rms_az >= 1.5 * at(feel, "lawn", 0.5).wk_rms_az
    assert shrubs.speed < 0.7 * lawn.speed


def test_coarse_gravel_shakes_more_than_fine(feel):
    assert at(feel, "gravel 1.5").wk_rms_az < at(feel, "gravel 4.5").wk_rms_az


def test_worn_ground_rides_worse_than_new(feel):
    assert at(feel, "asphalt").wk_rms_az < at(feel, "asphalt, worn").wk_rms_az
    assert at(feel, "concrete slabs, wear 0.2").wk_rms_az < at(feel, "concrete slabs, wear 0.9").wk_rms_az


def test_setts_ride_worse_than_worn_pavers(feel):
    assert at(feel, "cobbles").wk_rms_az >= at(feel, "pavers, wear 0.9").wk_rms_az


def test_mulch_rides_smoother_than_a_lawn_but_slower(feel):
    mulch, lawn = at(feel, "mulch"), at(feel, "lawn")
    assert mulch.wk_rms_az < lawn.wk_rms_az
    assert mulch.speed < 0.9 * lawn.speed            # rolling resistance: the cost is time


def test_vibration_grows_with_speed(feel):
    """The tyres' contact patches let more of the ground through as the speed rises (the cut-off
    v / contact length moves up through the frame's band).  Measured chairs give n ~ 1.6
    (Larivière et al. 2023); worn asphalt and setts reach 1.1-1.2 here (docs/terrain-feel.md).
    Tactile is left out: its 10 Hz dome line at 0.5 m/s sits on the frame's resonance;
    shrubs hold the chair below 0.5 m/s either way."""
    n = feel[1]
    for ground in ("pavers, wear 0.9", "concrete slabs, wear 0.2", "concrete slabs, wear 0.9"):
        assert 1.2 <= n[ground] <= 2.0, (ground, n[ground])
    for ground in ("asphalt, worn 0.9 (cracked)", "cobbles (10 cm setts)"):
        assert 1.0 <= n[ground] <= 2.0, (ground, n[ground])
    for ground in ("asphalt", "pavers, wear 0.1", "lawn, 6 cm", "gravel 1.5 cm", "gravel 4.5 cm"):
        assert n[ground] > 0.3, (ground, n[ground])


def test_a_ramp_foot_lip_at_the_ada_limit_doubles_the_dose_around_it():
    """A 13 mm lip (6 mm vertical, the rest bevelled 1:2) at 1 m/s against the same strip
    without it: the VDV of the 2 s around the crossing."""
    cfg = load_config(env={})
    plain, lip = (measure_threshold(h, 1.0, cfg).vdv for h in (0.0, 0.013))
    assert lip >= 2 * plain, (lip, plain)


def test_the_shipped_model_serves_worn_slabs_and_pavers_at_half_their_felt_ratio_or_more(feel):
    """Driving each class laid new and then worn, the shipped ``rca.onnx`` through the terrain
    service (``rca sim --calibrate --served rca``): worn costs more than new on every class,
    and on slabs and pavers the served ratio keeps at least half of the felt ratio in log
    terms (served ≥ felt^0.5).  Asphalt does not (1.46 against 2.61, models/README.md says
    why: in the training drive the most common new asphalt rides as rough as the cracked)."""
    cfg, strips = load_config(env={}), dict(STRIPS)
    for new, worn in WEAR_PAIRS:
        served = [measure_served(g, strips[g], cfg, "rca") for g in (new, worn)]
        assert all(s.frames == SERVED_FRAMES and s.model_id.startswith("rca.onnx@")
                   for s in served)
        felt = at(feel, worn).wk_rms_az / at(feel, new).wk_rms_az
        ratio = served[1].cost / served[0].cost
        assert felt > 2 and ratio > 1.2, (new, worn, felt, ratio)
        if not new.startswith("asphalt"):
            assert ratio >= felt ** 0.5, (new, worn, felt, ratio)
