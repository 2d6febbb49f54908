"""The paper's flight experiments (Sec. 5.1, 5.2) in simulation, with numeric thresholds."""

import pytest

from quadteleop.flight import FlightConfig, run_flight

pytestmark = pytest.mark.slow  # a tier: `make test-fast` leaves it out


def _run(**kw):
    return run_flight(FlightConfig(**kw)).metrics


def test_5_2_adaptive_tracking_of_the_circle_on_the_mixed_plant():
    m = _run(experiment="trajectory", pushes=False, duration_s=25.0)
    # README.md's results report ~0.2 mm RMS; a centimetre would mean a wrong term (e.g. x_d''
    # for x_d''', docs/equations.md, section 3).
    assert m["rms_position_error_m"] < 0.005
    assert m["max_position_error_m"] < 0.005
    assert m["final_mass_estimate_kg"] == pytest.approx(0.8, rel=0.02)
    assert m["steady_state_altitude_error_m"] < 0.005


def test_5_2_without_adaptation_the_height_is_not_reached():
    m = _run(experiment="trajectory", adapt=False, pushes=False, duration_s=20.0)
    assert m["steady_state_altitude_error_m"] > 0.1
    assert m["final_mass_estimate_kg"] == 0.55


def test_5_2_pushes_are_recovered_from():
    m = _run(experiment="trajectory", pushes=True, duration_s=25.0)
    assert 0.1 < m["push_peak_error"] < 0.6  # the push is felt (README: 0.35 m) ...
    assert m["push_recovery_s"] < 4.0  # ... and the error is back under 10 mm (README: 2.5 s)
    assert m["final_mass_estimate_kg"] == pytest.approx(0.8, rel=0.02)


def test_5_2_dynamic_plant_still_tracks():
    m = _run(experiment="trajectory", plant="dynamic", pushes=False, duration_s=20.0)
    assert m["rms_position_error_m"] < 0.005
    assert m["final_mass_estimate_kg"] == pytest.approx(0.8, rel=0.02)


def test_5_2_unmodelled_drag_costs_about_drag_force_over_k():
    # 0.1 N s/m at the circle's 0.81 m/s is 0.08 N the tracker does not model: about 13 mm.
    m = _run(experiment="trajectory", plant="dynamic", pushes=False, duration_s=20.0, drag_Nspm=0.1)
    assert 0.005 < m["rms_position_error_m"] < 0.03
    assert m["final_mass_estimate_kg"] == pytest.approx(0.8, rel=0.05)


def test_5_1_velocity_field_is_followed_and_mass_converges():
    m = _run(experiment="velocity-field", pushes=False, duration_s=20.0)
    assert m["rms_velocity_error_mps"] < 0.005
    assert m["rms_position_error_m"] < 0.005  # on the limit cycle
    assert m["final_mass_estimate_kg"] == pytest.approx(0.8, rel=0.02)


def test_5_1_without_adaptation_the_height_is_not_reached():
    m = _run(experiment="velocity-field", adapt=False, pushes=False, duration_s=20.0)
    assert m["steady_state_altitude_error_m"] > 0.1


def test_5_1_pushes_raise_the_velocity_error_which_then_decays():
    m = _run(experiment="velocity-field", pushes=True, duration_s=25.0)
    assert m["push_peak_error"] > 0.3  # m/s: the push is visible
    assert m["push_recovery_s"] < 4.0
    assert m["final_mass_estimate_kg"] == pytest.approx(0.8, rel=0.02)


def test_seed_changes_the_pushes_and_runs_are_deterministic():
    a = _run(experiment="trajectory", duration_s=14.0, seed=1, settle_s=4.0)
    b = _run(experiment="trajectory", duration_s=14.0, seed=1, settle_s=4.0)
    c = _run(experiment="trajectory", duration_s=14.0, seed=2, settle_s=4.0)
    keys = ["rms_position_error_m", "final_mass_estimate_kg", "push_peak_error"]
    assert [a[k] for k in keys] == [b[k] for k in keys]
    assert a["rms_position_error_m"] != c["rms_position_error_m"]
