"""The transfer-function hypoglycaemia predictor: exactness, alert, optional terms, cost."""

import math

import numpy as np
import pytest

from ap_controller.predictor import benchmark_predictor, HypoPredictor
from ap_controller.tf_model import simulate_tf, step_response

K, T, TAU, A = 2.0, 50.0, 15.0, 52.0


def _closed_form(h_since_step):
    """-K A (1 - exp(-(t - tau)/T)) for t > tau, the TF's step response, mg/dL."""
    s = np.maximum(np.asarray(h_since_step, dtype=float) - TAU, 0.0)
    return -K * A * (1.0 - np.exp(-s / T))


def test_step_without_cgm_change_predicts_the_tf_response():
    p = HypoPredictor(K, T, TAU)
    p.update(0.0, 0.0)
    p.update(60.0, A)
    pred = p.predict(60.0, 150.0)
    np.testing.assert_allclose(pred.times_min, 60.0 + np.arange(5.0, 61.0, 5.0))
    np.testing.assert_allclose(pred.bg_mgdl - 150.0, _closed_form(pred.times_min - 60.0),
                               atol=1e-9)
    assert not pred.alert and pred.minutes_to_threshold is None


@pytest.mark.parametrize('now', [60.0 + 1 / 60, 67.3, 75.0, 80.0, 140.0])
def test_prediction_later_in_the_step_at_one_hz(now):
    """Updates at 1 Hz, prediction between and on updates: still the exact response."""
    p = HypoPredictor(K, T, TAU)
    p.update(0.0, 0.0)
    t = 60.0
    while t <= now + 1e-12:
        p.update(t, A)
        t += 1.0 / 60.0
    pred = p.predict(now, 150.0)
    expected = _closed_form(pred.times_min - 60.0) - _closed_form(now - 60.0)
    np.testing.assert_allclose(pred.bg_mgdl - 150.0, expected, atol=1e-8)
    assert p.output(now) == pytest.approx(float(_closed_form(now - 60.0)), abs=1e-9)


def test_irregular_updates_agree_with_the_exact_discretisation():
    """A time-varying input, updated once a minute: the output equals the identification's
    zero-order-hold simulation, and extra updates with unchanged input change nothing."""
    rng = np.random.default_rng(5)
    u = np.clip(40.0 + 15.0 * rng.standard_normal(180), 0.0, None)
    y = simulate_tf(K, T, TAU, 1.0, u)
    p = HypoPredictor(K, T, TAU)
    for k in range(180):
        p.update(float(k), float(u[k]))
        assert p.output(float(k)) == pytest.approx(y[k], abs=1e-9)
        for extra in np.sort(rng.uniform(0.0, 1.0, 2)):
            p.update(k + float(extra) * 0.999, float(u[k]))
    # The history covers the inputs of the last tau minutes only: no output long before now.
    with pytest.raises(ValueError, match='history'):
        p.output(100.0)


def test_history_is_pruned():
    p = HypoPredictor(K, T, TAU)
    for k in range(20000):
        p.update(k / 60.0, A)
    assert len(p._t) - p._lo <= TAU * 60 + 2
    assert len(p._t) < TAU * 60 + 600


def test_steady_start_and_reset():
    p = HypoPredictor(K, T, TAU, initial_u_hr_bpm=A)
    p.update(100.0, A)
    np.testing.assert_allclose(p.predict(100.0, 130.0).bg_mgdl, 130.0, atol=1e-9)
    p.reset()
    p.update(0.0, A)
    assert p.predict(0.0, 130.0).bg_mgdl[-1] < 130.0


def test_alert_and_time_to_threshold():
    # 120 + closed form = 70 at -K A (1 - exp(-(h - tau)/T)) = -50.
    h_cross = TAU - T * math.log(1.0 - 50.0 / (K * A))
    p = HypoPredictor(K, T, TAU, sample_min=0.5)
    p.update(0.0, A)
    pred = p.predict(0.0, 120.0)
    assert pred.alert
    assert pred.minutes_to_threshold == pytest.approx(h_cross, abs=0.02)
    # At the default 5-min points the linear interpolation is within a minute.
    coarse = HypoPredictor(K, T, TAU)
    coarse.update(0.0, A)
    assert coarse.predict(0.0, 120.0).minutes_to_threshold == pytest.approx(h_cross, abs=1.0)
    # A 30-min horizon does not reach it; a high CGM never crosses; a low one is already below.
    short = HypoPredictor(K, T, TAU, horizon_min=30.0)
    short.update(0.0, A)
    assert short.predict(0.0, 120.0).minutes_to_threshold is None
    assert not short.predict(0.0, 120.0).alert
    assert coarse.predict(0.0, 250.0).minutes_to_threshold is None
    low = coarse.predict(0.0, 65.0)
    assert low.alert and low.minutes_to_threshold == 0.0
    # An alert horizon shorter than the trajectory.
    early = HypoPredictor(K, T, TAU, alert_horizon_min=30.0)
    early.update(0.0, A)
    e = early.predict(0.0, 120.0)
    assert e.minutes_to_threshold == pytest.approx(h_cross, abs=1.0) and not e.alert


def test_horizons_are_in_the_trajectory():
    p = HypoPredictor(K, T, TAU, horizon_min=(30.0, 45.0, 62.0), sample_min=10.0)
    np.testing.assert_allclose(p.offsets_min, [10, 20, 30, 40, 45, 50, 60, 62])


def test_trend_term_counts_only_what_the_model_does_not_explain():
    plain = HypoPredictor(K, T, TAU)
    trend = HypoPredictor(K, T, TAU, use_trend=True, trend_damping_min=20.0)
    for p in (plain, trend):
        p.update(0.0, A)
    now = 40.0
    for p in (plain, trend):
        p.update(now, A)
    model_slope = -K * A * math.exp(-(now - TAU) / T) / T   # dy/dt of the step response
    base = plain.predict(now, 150.0).bg_mgdl
    same = trend.predict(now, 150.0, cgm_trend_mgdl_per_min=model_slope).bg_mgdl
    np.testing.assert_allclose(same, base, atol=1e-9)
    more = trend.predict(now, 150.0, cgm_trend_mgdl_per_min=model_slope + 1.0).bg_mgdl
    h = trend.offsets_min
    np.testing.assert_allclose(more - base, 20.0 * (1.0 - np.exp(-h / 20.0)), atol=1e-9)
    # Without a trend value, no trend term.
    np.testing.assert_allclose(trend.predict(now, 150.0).bg_mgdl, base, atol=1e-9)


def test_iob_term():
    decaying = HypoPredictor(K, T, TAU, use_iob=True, cf_mgdl_per_u=50.0,
                             iob_activity=lambda s: np.exp(-s / 40.0) / 40.0, iob_age_min=30.0)
    decaying.update(0.0, 0.0)
    pred = decaying.predict(0.0, 150.0, iob_u=2.0)
    # An exponential activity: whatever its age, the fraction acting within h is 1 - e^(-h/40).
    expected = 150.0 - 2.0 * 50.0 * (1.0 - np.exp(-pred.offsets_min / 40.0))
    np.testing.assert_allclose(pred.bg_mgdl, expected, atol=0.01)
    default = HypoPredictor(K, T, TAU, use_iob=True, cf_mgdl_per_u=50.0)
    default.update(0.0, 0.0)
    drop = 150.0 - default.predict(0.0, 150.0, iob_u=1.0).bg_mgdl
    assert np.all(np.diff(drop) > 0) and 0.0 < drop[-1] < 50.0
    with pytest.raises(ValueError, match='cf_mgdl_per_u'):
        HypoPredictor(K, T, TAU, use_iob=True)


def test_input_errors():
    p = HypoPredictor(K, T, TAU)
    p.update(10.0, A)
    with pytest.raises(ValueError, match='before the last'):
        p.update(5.0, A)
    with pytest.raises(ValueError, match='finite'):
        p.update(11.0, float('nan'))
    with pytest.raises(ValueError, match='before the last update'):
        p.predict(9.0, 150.0)
    with pytest.raises(ValueError, match='T must be'):
        HypoPredictor(K, 0.0, TAU)
    # A heart rate below rest counts as no exercise (u_hr = max(0, HR - HR_b)).
    q = HypoPredictor(K, T, TAU)
    q.update(0.0, -20.0)
    np.testing.assert_allclose(q.predict(0.0, 150.0).bg_mgdl, 150.0)


def test_benchmark_reports_microseconds():
    ns = benchmark_predictor(n=2000)
    assert 0.0 < ns < 1e6   # generous: slow CI machines; the typical cost is microseconds


def test_step_response_equals_scipys_simulation_of_the_transfer_function():
    """G(s) = -K e^{-s tau} / (T s + 1), integrated by scipy (not our formula): the delay as
    a step that starts at tau, the lag as scipy's state-space solution."""
    from scipy import signal
    t = np.arange(0.0, 400.0, 0.5)
    u = np.where(t >= TAU, A, 0.0)
    _, y, _ = signal.lsim(signal.lti([-K], [T, 1.0]), u, t, interp=False)
    np.testing.assert_allclose(step_response(K, T, TAU, t, A), y, atol=1e-9 * K * A)


# -- post-exercise model, dead zone, bout length, doses (issue 11) ---------------------------

def _exercise_then_rest(pred, end=45.0, rise=A):
    """A bout from 0 to ``end`` at 1-min updates, then rest until ``end`` + 30."""
    for k in range(int(end) + 31):
        pred.update(float(k), rise if k < end else 0.0)


def test_plain_tf_springs_back_after_exercise_and_the_recovery_model_holds():
    """The issue's finding: 30 min after the end the plain TF predicts a rebound of tens of
    mg/dL; with rho = 0 the accumulated drop holds (only the slow fade of the held part)."""
    plain = HypoPredictor(K, T, TAU)
    hold = HypoPredictor(K, T, TAU, recovery_fraction=0.0, recovery_min=10.0)
    for p in (plain, hold):
        _exercise_then_rest(p)
    now = 75.0
    rebound = plain.predict(now, 60.0).bg_mgdl[-1] - 60.0
    held = hold.predict(now, 60.0).bg_mgdl[-1] - 60.0
    assert rebound > 25.0
    drop = hold.output(now)
    assert drop < -50.0
    # The held drop fades with hold_min only: 60 min ahead, drop (e^(-60/180) - 1) at most.
    assert 0.0 < held <= -drop * (1.0 - math.exp(-60.0 / 180.0)) + 1e-9
    i30 = int(np.flatnonzero(plain.offsets_min == 30.0)[0])
    assert (hold.predict(now, 60.0).bg_mgdl[i30] - 60.0
            < 0.5 * (plain.predict(now, 60.0).bg_mgdl[i30] - 60.0))


def test_recovery_fraction_one_at_T_is_the_plain_transfer_function():
    rng = np.random.default_rng(2)
    u = np.where(rng.uniform(size=240) < 0.5, 0.0, 40.0 + 10.0 * rng.standard_normal(240))
    plain = HypoPredictor(K, T, TAU)
    same = HypoPredictor(K, T, TAU, recovery_fraction=1.0, recovery_min=T)
    for k in range(240):
        for p in (plain, same):
            p.update(float(k), float(u[k]))
        if k % 5 == 0:
            np.testing.assert_allclose(same.predict(float(k), 120.0).bg_mgdl,
                                       plain.predict(float(k), 120.0).bg_mgdl, atol=1e-9)


def test_recovery_returns_with_its_own_time_constant():
    p = HypoPredictor(K, T, TAU, recovery_fraction=0.75, recovery_min=10.0)
    for k in range(61):
        p.update(float(k), A if k < 45 else 0.0)
    drop = p.output(45.0 + TAU)   # the drop at the end, seen tau later
    p.update(80.0, 0.0)
    # 20 min after the switch reaches the output: 3/4 recovered with exp(-20/10), 1/4 held.
    expected = drop * (0.75 * math.exp(-2.0) + 0.25 * math.exp(-20.0 / 180.0))
    assert p.output(45.0 + TAU + 20.0) == pytest.approx(expected, rel=1e-9)


def test_same_instant_switch_does_not_depend_on_update_order():
    a = HypoPredictor(K, T, TAU, recovery_fraction=0.5, recovery_min=10.0)
    b = HypoPredictor(K, T, TAU, recovery_fraction=0.5, recovery_min=10.0)
    for k in range(40):
        a.update(float(k), A)
        b.update(float(k), A)
    a.update(40.0, 0.0)
    b.update(40.0, A)     # the same instant, a different value first
    b.update(40.0, 0.0)
    for now in (41.0, 60.0):
        for p in (a, b):
            p.update(now, 0.0)
        np.testing.assert_allclose(a.predict(now, 100.0).bg_mgdl,
                                   b.predict(now, 100.0).bg_mgdl, atol=1e-12)


def test_dead_zone_keeps_resting_noise_out():
    rng = np.random.default_rng(4)
    noisy = np.maximum(3.0 * rng.standard_normal(600), 0.0)   # HR_b + N(0, 3 bpm)
    paper = HypoPredictor(K, T, TAU)
    gated = HypoPredictor(K, T, TAU, exercise_threshold_bpm=10.0)
    for k in range(600):
        paper.update(float(k), float(noisy[k]))
        gated.update(float(k), float(noisy[k]))
    assert gated.output(599.0) == 0.0
    assert paper.output(599.0) < -1.0   # a linear model reads rest as light exercise
    assert gated.effective_input(10.0) == 0.0 and gated.effective_input(10.5) == 10.5


def test_bout_length_ends_the_predicted_drop():
    held = HypoPredictor(K, T, TAU, recovery_fraction=1.0, recovery_min=10.0)
    ends = HypoPredictor(K, T, TAU, recovery_fraction=1.0, recovery_min=10.0, session_min=30.0)
    for p in (held, ends):
        for k in range(21):
            p.update(float(k), A)
    h, e = held.predict(20.0, 150.0).bg_mgdl, ends.predict(20.0, 150.0).bg_mgdl
    offsets = held.offsets_min
    # Until the expected end reaches the output (10 min + tau ahead) the two agree; after it
    # the bout has stopped and the drop recovers.
    before = offsets <= 10.0 + TAU
    np.testing.assert_allclose(e[before], h[before], atol=1e-9)
    assert np.all(e[~before] > h[~before])
    assert e[-1] > e[int(np.flatnonzero(before)[-1])]


def test_dose_effect_is_the_insulin_and_carbohydrate_still_to_act():
    from t1d_common.insulin import ExponentialInsulin
    curve = ExponentialInsulin()
    p = HypoPredictor(K, T, TAU, use_doses=True, cf_mgdl_per_u=40.0, cr_g_per_u=10.0)
    p.update(0.0, 0.0)
    p.add_bolus(-60.0, 2.0)
    h = p.offsets_min
    expected = -40.0 * 2.0 * (curve.iob_fraction(60.0) - curve.iob_fraction(60.0 + h))
    np.testing.assert_allclose(p.predict(0.0, 150.0).bg_mgdl - 150.0, expected, atol=1e-9)
    p.add_carbs(-30.0, 36.0)   # 36 g over 180 min, 30 min in: 4 mg/dL per g x 0.2 g/min
    more = p.predict(0.0, 150.0).bg_mgdl - 150.0
    np.testing.assert_allclose(more - expected, 4.0 * 36.0 * h / 180.0, atol=1e-9)
    effect, slope = p.dose_effect(0.0)
    assert slope == pytest.approx(-80.0 * float(curve.activity(60.0)) + 4.0 * 36.0 / 180.0)
    # The trend term adds only what neither the model nor the doses explain.
    q = HypoPredictor(K, T, TAU, use_doses=True, use_trend=True, cf_mgdl_per_u=40.0,
                      cr_g_per_u=10.0)
    q.update(0.0, 0.0)
    q.add_bolus(-60.0, 2.0)
    q.add_carbs(-30.0, 36.0)
    np.testing.assert_allclose(q.predict(0.0, 150.0, cgm_trend_mgdl_per_min=slope).bg_mgdl,
                               150.0 + more, atol=1e-9)
    with pytest.raises(ValueError, match='cr_g_per_u'):
        HypoPredictor(K, T, TAU, use_doses=True, cf_mgdl_per_u=40.0)
    with pytest.raises(ValueError, match='units'):
        p.add_bolus(0.0, -1.0)


def test_new_options_are_validated():
    for bad in (dict(recovery_fraction=1.5), dict(recovery_fraction=0.5, recovery_min=0.0),
                dict(exercise_threshold_bpm=-1.0), dict(session_min=0.0),
                dict(hold_min=float('nan'))):
        with pytest.raises(ValueError):
            HypoPredictor(K, T, TAU, **bad)
