"""Consensus CGM metrics on synthetic traces whose answers are known by hand."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from t1d_ap.metrics import (
    exercise_metrics, glucose_metrics, population_summary, risk_function, sample_weights)

# Kovatchev risk r = 10 f^2, f = 1.509 (ln(BG)^1.084 - 5.381), worked out once by hand
# (scalar arithmetic, not this package): ln 50 = 3.91202, 3.91202^1.084 = 4.38695,
# f = -1.50001, r = 22.5004; ln 300 = 5.70378, ^1.084 = 6.60208, f = 1.84261, r = 33.9520;
# ln 40 = 3.68888, ^1.084 = 4.11636, f = -1.90834, r = 36.4175;
# ln 100 = 4.60517, ^1.084 = 5.23550, f = -0.21956, r = 0.48205.
RISK_50 = 22.5004
RISK_300 = 33.9520
RISK_40 = 36.4175
RISK_100 = 0.48205


def _minutes(n):
    return np.arange(n, dtype=float)


def _plain(value):
    """Tell whether value is built only of JSON's plain Python types."""
    if isinstance(value, dict):
        return all(isinstance(k, str) and _plain(v) for k, v in value.items())
    if isinstance(value, list):
        return all(_plain(v) for v in value)
    return value is None or type(value) in (int, float, bool, str)


def _dip(n, start, length, low, base=100.0):
    g = np.full(n, base)
    g[start:start + length] = low
    return g


# --------------------------------------------------------------------------- time in ranges

def test_constant_100_is_all_in_range():
    m = glucose_metrics(_minutes(1441), np.full(1441, 100.0))
    assert m['tir_pct'] == pytest.approx(100.0)
    assert m['tbr70_pct'] == 0.0 and m['tbr54_pct'] == 0.0
    assert m['tar180_pct'] == 0.0 and m['tar250_pct'] == 0.0
    assert m['mean_mgdl'] == pytest.approx(100.0)
    assert m['sd_mgdl'] == pytest.approx(0.0, abs=1e-9)
    assert m['cv_pct'] == pytest.approx(0.0, abs=1e-9)
    assert m['gmi_pct'] == pytest.approx(3.31 + 2.392)
    assert m['hbgi'] == 0.0  # 100 mg/dL is below the risk scale's centre (112.5 mg/dL)
    assert m['lbgi'] == pytest.approx(RISK_100, abs=1e-4)
    assert m['hypo_l1_events'] == 0 and m['hypo_l2_events'] == 0
    assert m['n_samples'] == 1441 and m['n_missing'] == 0
    assert m['minutes_valid'] == 1441.0 and m['coverage_pct'] == pytest.approx(100.0)


def test_range_boundaries_follow_the_consensus():
    # 70 and 180 are in range; 54 is below 70 but not below 54; 250 is above 180, not 250.
    m = glucose_metrics(_minutes(4), [54.0, 70.0, 180.0, 250.0])
    assert m['tir_pct'] == pytest.approx(50.0)
    assert m['tbr70_pct'] == pytest.approx(25.0)
    assert m['tbr54_pct'] == 0.0
    assert m['tar180_pct'] == pytest.approx(25.0)
    assert m['tar250_pct'] == 0.0


def test_ranges_are_cumulative_and_add_up():
    rng = np.random.default_rng(3)
    g = rng.uniform(40, 350, 500)
    m = glucose_metrics(_minutes(500), g)
    assert m['tir_pct'] + m['tbr70_pct'] + m['tar180_pct'] == pytest.approx(100.0)
    assert m['tbr54_pct'] <= m['tbr70_pct'] and m['tar250_pct'] <= m['tar180_pct']
    assert m['tbr54_pct'] == pytest.approx(100.0 * np.mean(g < 54))


def test_mean_sd_cv_gmi_of_a_two_level_trace():
    m = glucose_metrics(_minutes(100), np.tile([100.0, 200.0], 50))
    assert m['mean_mgdl'] == pytest.approx(150.0)
    assert m['sd_mgdl'] == pytest.approx(50.0)  # population SD
    assert m['cv_pct'] == pytest.approx(100.0 / 3.0)
    assert m['gmi_pct'] == pytest.approx(3.31 + 0.02392 * 150.0)


# --------------------------------------------------------------------------- risk indices

def test_risk_function_at_hand_computed_points():
    f, r = risk_function([50.0, 300.0, 40.0, 112.5])
    assert r[:3] == pytest.approx([RISK_50, RISK_300, RISK_40], abs=1e-3)
    assert f[0] < 0 < f[1]
    assert abs(f[3]) < 1e-3  # the scale is centred at 112.5 mg/dL


def test_lbgi_hbgi_average_over_all_readings():
    # Half the time at 50, half at 300: each index averages its risk over every reading, with
    # zero on the other side, so it is half the single-level risk.
    m = glucose_metrics(_minutes(200), np.repeat([50.0, 300.0], 100))
    assert m['lbgi'] == pytest.approx(RISK_50 / 2, abs=1e-3)
    assert m['hbgi'] == pytest.approx(RISK_300 / 2, abs=1e-3)
    m = glucose_metrics(_minutes(60), np.full(60, 40.0))
    assert m['lbgi'] == pytest.approx(RISK_40, abs=1e-3) and m['hbgi'] == 0.0


# --------------------------------------------------------------------------- events

def test_twenty_minutes_at_60_is_one_level1_event():
    m = glucose_metrics(_minutes(300), _dip(300, 100, 20, 60.0))
    assert m['hypo_l1_events'] == 1 and m['hypo_l2_events'] == 0
    (ev,) = m['hypo_l1']
    assert ev == dict(start_min=100.0, end_min=120.0, duration_min=20.0, nadir_mgdl=60.0,
                      ended=True)


def test_ten_minutes_at_60_is_no_event():
    m = glucose_metrics(_minutes(300), _dip(300, 100, 10, 60.0))
    assert m['hypo_l1_events'] == 0
    assert m['tbr70_pct'] == pytest.approx(100.0 * 10 / 300)


@pytest.mark.parametrize('length, events', [(14, 0), (15, 1)])
def test_event_needs_fifteen_minutes(length, events):
    m = glucose_metrics(_minutes(300), _dip(300, 100, length, 60.0))
    assert m['hypo_l1_events'] == events


def test_level2_event_is_also_a_level1_event():
    m = glucose_metrics(_minutes(300), _dip(300, 100, 20, 50.0))
    assert m['hypo_l1_events'] == 1 and m['hypo_l2_events'] == 1
    assert m['hypo_l2'][0]['nadir_mgdl'] == 50.0


@pytest.mark.parametrize('recovery, events', [(10, 1), (14, 1), (15, 2), (30, 2)])
def test_event_ends_only_after_fifteen_minutes_at_or_above(recovery, events):
    g = _dip(400, 100, 20, 60.0)
    g[120 + recovery:140 + recovery] = 55.0
    m = glucose_metrics(_minutes(400), g)
    assert m['hypo_l1_events'] == events
    if events == 1:
        # One long event: it runs to the end of the second dip and keeps its lowest reading.
        (ev,) = m['hypo_l1']
        assert ev['end_min'] == 140.0 + recovery and ev['nadir_mgdl'] == 55.0


def test_recovery_at_exactly_the_threshold_ends_the_event():
    g = _dip(300, 100, 20, 60.0)
    g[120:140] = 70.0  # "at or above"
    m = glucose_metrics(_minutes(300), g)
    assert m['hypo_l1_events'] == 1 and m['hypo_l1'][0]['end_min'] == 120.0


def test_event_still_open_at_the_end_of_the_trace():
    m = glucose_metrics(_minutes(120), _dip(120, 100, 20, 60.0))
    (ev,) = m['hypo_l1']
    assert ev['ended'] is False and ev['end_min'] is None
    assert ev['start_min'] == 100.0 and ev['duration_min'] == 20.0


def test_cgm_every_5_min_needs_three_readings_below():
    t = np.arange(0.0, 300.0, 5.0)
    g3 = np.full(t.size, 120.0)
    g3[20:23] = 60.0
    g2 = np.full(t.size, 120.0)
    g2[20:22] = 60.0
    assert glucose_metrics(t, g3)['hypo_l1_events'] == 1
    assert glucose_metrics(t, g2)['hypo_l1_events'] == 0


def test_a_reading_before_a_gap_does_not_make_an_event():
    # One reading at 60 and then an hour without data: not 15 min of hypoglycaemia.
    t = np.array([0.0, 5.0, 10.0, 70.0, 75.0, 80.0])
    m = glucose_metrics(t, [100.0, 100.0, 60.0, 100.0, 100.0, 100.0])
    assert m['hypo_l1_events'] == 0
    # The gap is missing time: each reading stands for 5 min only.
    assert m['minutes_valid'] == 30.0
    assert m['tbr70_pct'] == pytest.approx(100.0 / 6)
    assert m['coverage_pct'] == pytest.approx(100.0 * 30 / 85)


# --------------------------------------------------------------------------- weights, NaN

def test_irregular_samples_weigh_by_the_time_to_the_next():
    # Weights 10, 5 and, for the last, the median interval 7.5 min.
    t = [0.0, 10.0, 15.0]
    assert sample_weights(t) == pytest.approx([10.0, 5.0, 7.5])
    m = glucose_metrics(t, [60.0, 100.0, 100.0])
    assert m['tbr70_pct'] == pytest.approx(100.0 * 10 / 22.5)  # unweighted would be 33.3
    assert m['mean_mgdl'] == pytest.approx((600 + 500 + 750) / 22.5)


def test_weights_treat_long_intervals_as_gaps():
    assert sample_weights([0.0, 5.0, 10.0, 40.0, 45.0]) == pytest.approx([5, 5, 5, 5, 5])
    assert sample_weights([0.0, 5.0, 10.0, 40.0, 45.0], max_gap_min=30.0) == pytest.approx(
        [5, 5, 30, 5, 5])
    assert sample_weights([3.0]) == pytest.approx([1.0])


def test_nan_samples_are_ignored_and_counted():
    g = _dip(101, 40, 20, 60.0)
    g[50:60] = np.nan  # the second half of the dip is lost
    m = glucose_metrics(_minutes(101), g)
    assert m['n_missing'] == 10 and m['n_samples'] == 101
    assert m['minutes_valid'] == 91.0
    assert m['coverage_pct'] == pytest.approx(100.0 * 91 / 101)
    assert m['tbr70_pct'] == pytest.approx(100.0 * 10 / 91)
    # Only 10 min below were seen: no event (missing minutes are not assumed low).
    assert m['hypo_l1_events'] == 0
    assert math.isfinite(m['mean_mgdl'])


def test_a_short_nan_run_inside_a_dip_keeps_it_consecutive():
    g = _dip(200, 50, 30, 60.0)
    g[60:65] = np.nan
    m = glucose_metrics(_minutes(200), g)
    assert m['hypo_l1_events'] == 1 and m['hypo_l1'][0]['start_min'] == 50.0


def test_inf_and_non_positive_values_are_missing():
    m = glucose_metrics(_minutes(6), [100.0, np.inf, -5.0, 0.0, 100.0, 100.0])
    assert m['n_missing'] == 3 and m['mean_mgdl'] == pytest.approx(100.0)


def test_all_missing_gives_none():
    m = glucose_metrics(_minutes(10), np.full(10, np.nan))
    assert m['n_missing'] == 10 and m['minutes_valid'] == 0.0
    assert m['tir_pct'] is None and m['lbgi'] is None and m['mean_mgdl'] is None
    assert m['hypo_l1_events'] == 0
    json.dumps(m)


def test_output_is_plain_json():
    rng = np.random.default_rng(0)
    g = 120 + 60 * np.sin(np.arange(1000) / 50.0) + rng.normal(0, 5, 1000)
    g[10] = np.nan
    m = glucose_metrics(np.arange(1000), g)
    assert _plain(m)
    assert json.loads(json.dumps(m)) == m
    e = exercise_metrics(np.arange(1000), g, 100, 160)
    assert _plain(e) and json.loads(json.dumps(e)) == e


@pytest.mark.parametrize('t, g', [
    ([0, 1, 1, 2], [100] * 4),      # not strictly increasing
    ([0, 2, 1], [100] * 3),
    ([0, 1, 2], [100] * 2),         # lengths differ
    ([], []),
    ([0, np.nan, 2], [100] * 3),
])
def test_bad_traces_are_rejected(t, g):
    with pytest.raises(ValueError):
        glucose_metrics(t, g)


# --------------------------------------------------------------------------- exercise

def _v_shaped():
    """150 mg/dL until 100 min, down 1.5 mg/dL/min to 60 at 160, up 1 mg/dL/min to 120."""
    t = _minutes(401)
    g = np.where(t < 100, 150.0, 150.0 - 1.5 * (t - 100))
    g = np.where(t > 160, 60.0 + (t - 160), g)
    return t, np.minimum(g, np.where(t > 160, 120.0, np.inf))


def test_exercise_nadir_and_drop():
    t, g = _v_shaped()
    e = exercise_metrics(t, g, 100, 145)
    assert e['glucose_start_mgdl'] == 150.0
    assert e['glucose_end_mgdl'] == pytest.approx(150.0 - 1.5 * 45)
    assert e['nadir_mgdl'] == 60.0 and e['nadir_t_min'] == 160.0
    assert e['drop_mgdl'] == 90.0
    # The last exercise minute is 144: 150 - 1.5 * 44.
    assert e['nadir_exercise_mgdl'] == pytest.approx(84.0)
    # Below 70 on the way down at 154..160 (7 min) and up at 161..169 (9 min), all after.
    assert e['tbr70_exercise_min'] == 0.0
    assert e['tbr70_after_min'] == 16.0 and e['tbr70_window_min'] == 16.0
    assert e['tbr54_window_min'] == 0.0
    assert e['minutes_valid'] == 45.0 + 120.0 and e['window_end_min'] == 265.0
    assert e['tbr70_window_pct'] == pytest.approx(100.0 * 16 / 165)


def test_a_short_recovery_window_misses_the_late_nadir():
    t, g = _v_shaped()
    e = exercise_metrics(t, g, 100, 145, after_min=10)
    assert e['nadir_mgdl'] == pytest.approx(150.0 - 1.5 * 54)  # minute 154
    assert e['tbr70_after_min'] == 1.0


def test_exercise_on_5_min_cgm_uses_the_reading_that_covers_the_start():
    t = np.arange(0.0, 400.0, 5.0)
    g = 200.0 - 0.5 * t
    e = exercise_metrics(t, g, 32, 62, after_min=0)
    assert e['glucose_start_mgdl'] == 200.0 - 15.0  # the reading at 30 min covers [30, 35)
    assert e['glucose_end_mgdl'] == 200.0 - 30.0    # the reading at 60 min covers 62
    assert e['nadir_mgdl'] == 200.0 - 30.0
    assert e['minutes_valid'] == 30.0
    assert e['drop_mgdl'] == 15.0


def test_drop_is_never_negative_and_missing_start_is_none():
    t, g = _minutes(300), np.linspace(80, 200, 300)  # rising through exercise
    e = exercise_metrics(t, g, 50, 100)
    assert e['drop_mgdl'] == 0.0 and e['nadir_t_min'] == 50.0
    g[50] = np.nan
    e = exercise_metrics(t, g, 50, 100)
    assert e['glucose_start_mgdl'] is None and e['drop_mgdl'] is None
    assert e['nadir_mgdl'] == pytest.approx(g[51])


def test_window_past_the_data_is_cut_short():
    t, g = _v_shaped()
    e = exercise_metrics(t, g, 350, 380)
    assert e['minutes_valid'] == 51.0  # minutes 350..400
    assert e['window_end_min'] == 500.0


@pytest.mark.parametrize('start, end, after', [(10, 10, 120), (20, 10, 120), (0, 10, -1),
                                               (0, np.nan, 120)])
def test_bad_exercise_windows_are_rejected(start, end, after):
    with pytest.raises(ValueError):
        exercise_metrics(_minutes(100), np.full(100, 100.0), start, end, after)


# --------------------------------------------------------------------------- population

def test_population_median_and_iqr():
    s = population_summary([dict(x=v) for v in (5, 1, 4, 2, 3)])
    assert s['x'] == dict(n=5, median=3.0, q25=2.0, q75=4.0, iqr=2.0)
    s = population_summary([dict(x=v) for v in (1.0, 2.0, 3.0, 4.0)])
    assert s['x'] == dict(n=4, median=2.5, q25=1.75, q75=3.25, iqr=1.5)


def test_population_skips_missing_and_non_numeric():
    ds = [dict(a=1.0, b=None, c=[1, 2], d=True, e='x'),
          dict(a=float('nan'), b=None),
          dict(a=3.0, f=np.float32(2.0)),
          dict(b=None)]
    s = population_summary(ds)
    assert list(s) == ['a', 'f']
    assert s['a']['n'] == 2 and s['a']['median'] == 2.0
    assert s['f'] == dict(n=1, median=2.0, q25=2.0, q75=2.0, iqr=0.0)
    assert population_summary([dict(a=1.0), dict(a=None)])['a']['n'] == 1
    assert population_summary([]) == {}


def test_population_of_glucose_metrics_is_plain_json():
    t = _minutes(500)
    ms = [glucose_metrics(t, _dip(500, 100, k * 10, 60.0)) for k in range(5)]
    s = population_summary(ms)
    assert s['hypo_l1_events'] == dict(n=5, median=1.0, q25=0.0, q75=1.0, iqr=1.0)
    assert s['tbr70_pct']['median'] == pytest.approx(100.0 * 20 / 500)
    assert 'hypo_l1' not in s
    assert _plain(s) and json.loads(json.dumps(s)) == s


def test_metrics_module_imports_neither_ros_nor_matplotlib():
    probe = Path(__file__).resolve().parent / 'scripts' / 'import_probe.py'
    out = subprocess.run([sys.executable, probe, 't1d_ap.metrics'], check=True,
                         capture_output=True, text=True).stdout
    assert json.loads(out)['loaded'] == []     # neither rclpy nor matplotlib
