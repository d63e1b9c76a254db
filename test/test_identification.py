"""Transfer-function identification (PEM, delay grid), FIT/RMSE, Bode, beta, `t1d-ap identify`."""

import json
import math
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest

from ap_controller.exercise_session import exercise_window, ExerciseSession, step_input
from ap_controller.fit_metrics import fit_index, rmse
from ap_controller.identification import identify
from ap_controller.pem import fit_transfer_function
from ap_controller.tf_model import bode, delay_samples, simulate_tf, step_response
from t1d_ap.testing.cli import run_cli
from t1d_common.records import Bout
from virtual_patient.beta_fit import fit_beta
from virtual_patient.params import get_patient
from virtual_patient.simulator import Scenario, simulate

T1D_AP = Path(sys.executable).with_name('t1d-ap')


def control_arm_scenario():
    """The paper's control arm before the meal: 60 min rest, 45 min at +52 bpm, 30 min rest."""
    return Scenario(minutes=135, bouts=(Bout(60.0, 45.0, 52.0),))


def _synthetic(K, T, tau, dt, minutes, amplitude=50.0, noise_sd=0.0, seed=0, y0=150.0):
    """Glucose of the model itself for a step at t = 0 lasting the whole record."""
    t = np.arange(0.0, minutes + dt / 2, dt)
    u = np.full_like(t, amplitude)
    g = y0 + simulate_tf(K, T, tau, dt, u)
    g += noise_sd * np.random.default_rng(seed).standard_normal(len(t))
    return t, g, u


def test_zoh_discretisation_is_exact_for_a_step():
    """The discrete model equals the continuous step response at every sample."""
    t = np.arange(0.0, 120.0, 5.0)
    y = simulate_tf(2.0, 40.0, 15.0, 5.0, np.full_like(t, 52.0))
    # Sample k holds y(t_k): the input held from t = 0 reaches the output tau later.
    np.testing.assert_allclose(y, step_response(2.0, 40.0, 15.0, t, 52.0), atol=1e-10)


def test_noise_free_data_are_recovered_exactly():
    t, g, u = _synthetic(2.7, 103.8, 15.0, 1.0, 150.0)
    res = fit_transfer_function(t, g, u)
    assert res.tau_min == 15.0
    assert res.K_mgdl_per_bpm == pytest.approx(2.7, rel=1e-5)
    assert res.T_min == pytest.approx(103.8, rel=1e-5)
    assert res.fit == pytest.approx(1.0, abs=1e-6)
    assert res.rmse_mgdl < 1e-6
    assert set(res.cost_by_tau) == set(float(x) for x in range(31))
    assert min(res.cost_by_tau, key=res.cost_by_tau.get) == 15.0


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_known_tf_plus_noise_is_recovered(seed):
    """K and T within 5 %, tau within the grid step, from 1-min data with 1 mg/dL noise."""
    K, T, tau = 2.0, 40.0, 12.0
    t, g, u = _synthetic(K, T, tau, 1.0, 120.0, noise_sd=1.0, seed=seed)
    res = fit_transfer_function(t, g, u, fit_offset=True)
    assert res.K_mgdl_per_bpm == pytest.approx(K, rel=0.05)
    assert res.T_min == pytest.approx(T, rel=0.05)
    assert abs(res.tau_min - tau) <= 1.0
    assert res.fit > 0.95


def test_known_tf_plus_noise_at_cgm_rate():
    """5-min samples (a CGM): the delay grid steps by 5 min and tau is found within it."""
    K, T, tau = 1.5, 30.0, 10.0
    t, g, u = _synthetic(K, T, tau, 5.0, 150.0, noise_sd=0.5, seed=3)
    res = fit_transfer_function(t, g, u)
    assert res.dt_min == 5.0
    assert sorted(res.cost_by_tau) == [0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0]
    assert abs(res.tau_min - tau) <= 5.0
    assert res.K_mgdl_per_bpm == pytest.approx(K, rel=0.05)
    assert res.T_min == pytest.approx(T, rel=0.05)


def test_a_ramp_only_identifies_the_slope_and_says_so():
    """A window much shorter than T: the optimum runs to a bound along K/T, with a warning."""
    t = np.arange(0.0, 31.0)
    g = 150.0 - 0.5 * t
    res = fit_transfer_function(t, g, np.full_like(t, 50.0), tau_grid_min=[0.0])
    assert res.K_mgdl_per_bpm / res.T_min * 50.0 == pytest.approx(0.5, rel=0.02)
    assert res.warnings and 'initial slope' in res.warnings[0]


def test_fit_and_rmse_on_a_hand_example():
    y = [1.0, 2.0, 3.0, 4.0]
    yhat = [1.0, 2.0, 3.0, 5.0]
    # ||yhat - y|| = 1, ||y - 2.5|| = sqrt(5): FIT = 1 - 1/sqrt(5).
    assert fit_index(y, yhat) == pytest.approx(1.0 - 1.0 / math.sqrt(5.0))
    assert rmse(y, yhat) == pytest.approx(0.5)
    assert fit_index(y, [10.0, 10.0, 10.0, 10.0]) == 0.0   # max(0, .)
    assert fit_index(y, y) == 1.0
    # FIT and RMSE do not depend on the offset the change is measured from.
    assert fit_index(np.add(y, 100), np.add(yhat, 100)) == pytest.approx(fit_index(y, yhat))


def test_bode_dc_gain_corner_and_phase():
    K, T, tau = 2.7, 100.0, 15.0
    mag, phase = bode(K, T, tau, np.array([0.0, 1.0 / T]))
    assert mag[0] == pytest.approx(20.0 * math.log10(K))
    assert mag[0] - mag[1] == pytest.approx(10.0 * math.log10(2.0))   # the -3 dB corner
    assert phase[0] == pytest.approx(180.0)
    assert phase[1] == pytest.approx(180.0 - 45.0 - math.degrees(tau / T))


def test_exercise_window_from_a_noisy_heart_rate():
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 180.0)
    hr = 68.0 + 2.0 * rng.standard_normal(len(t))
    hr[40:95] += 50.0
    hr[60] = 70.0   # a one-minute strap glitch does not split the session
    hr[150:153] += 40.0   # a short burst later is not the session
    win = exercise_window(t, hr)
    assert (win.start_min, win.end_min) == (40.0, 95.0)
    assert win.hr_b_bpm == pytest.approx(np.median(hr[:40]))
    assert win.amplitude_bpm == pytest.approx(np.max(hr[40:95]) - win.hr_b_bpm)
    # Given HR_b and a given window.
    given = exercise_window(t, hr, hr_b_bpm=68.0, window=(45.0, 90.0))
    assert (given.start_min, given.end_min, given.hr_b_bpm) == (45.0, 90.0, 68.0)
    u = step_input(t, win)
    assert u[39] == 0.0 and u[40] == win.amplitude_bpm and u[94] > 0 and u[95] == 0.0


def test_exercise_window_errors_name_the_problem():
    t = np.arange(0.0, 100.0)
    with pytest.raises(ValueError, match='no exercise found'):
        exercise_window(t, np.full_like(t, 70.0))
    hr = np.full_like(t, 130.0)
    hr[50:] = 70.0
    with pytest.raises(ValueError, match='--hr-baseline'):
        exercise_window(t, hr, window=(0.0, 50.0))
    with pytest.raises(ValueError, match='whole number'):
        delay_samples(2.5, 1.0)


def test_identify_too_few_samples():
    t = np.arange(0.0, 100.0)
    hr = np.where((t >= 50) & (t < 53), 120.0, 70.0)
    with pytest.raises(ValueError, match='too few glucose samples'):
        identify(t, np.full_like(t, 120.0), t, hr)


def test_beta_is_recovered_from_the_models_own_output():
    patient = get_patient('adult#003').with_exercise(beta_per_bpm=0.1016)
    scenario = control_arm_scenario()
    sim = simulate([], scenario, sensor_noise=False, patients=[patient])
    window = ExerciseSession(60.0, 105.0, patient.hr_b_bpm, 52.0)
    start = get_patient('adult#003').with_exercise(beta_per_bpm=0.005)
    res = fit_beta(start, scenario, sim.t_min, sim.bg_mgdl[0], window)
    assert res.beta_per_bpm == pytest.approx(0.1016, rel=0.05)
    assert res.rmse_mgdl < 0.5
    assert res.n == 46


def _run(*argv):
    """Run ``t1d-ap ARGV`` in its own process (the installed console script)."""
    return subprocess.run([str(T1D_AP), *argv], capture_output=True, text=True, timeout=300)


def _identify(*argv):
    """``t1d-ap identify ARGV`` in this process (scipy imported once, not per call)."""
    return run_cli('identify', *argv)


@pytest.fixture(scope='module')
def sim_csv(tmp_path_factory):
    path = tmp_path_factory.mktemp('identify') / 'sim.csv'
    proc = _run('simulate', '--patient', 'adult#003', '--minutes', '240', '--exercise',
                '60:45:52', '--no-sensor-noise', '--csv', str(path))
    assert proc.returncode == 0, proc.stderr
    return path


def test_cli_identify_json(sim_csv, tmp_path):
    bode_csv = tmp_path / 'bode.csv'
    proc = _identify(str(sim_csv), '--json', '--bode', str(bode_csv))
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1
    obj = json.loads(lines[0])
    assert set(obj) == {'patient', 'K', 'T', 'tau', 'fit', 'rmse'}
    assert obj['patient'] == 'adult#003'
    assert obj['fit'] > 0.9 and obj['K'] > 0 and obj['T'] > 0
    header, *rows = bode_csv.read_text().splitlines()
    assert header == 'patient,w_rad_per_min,magnitude_db,phase_deg'
    first = rows[0].split(',')
    assert float(first[2]) == pytest.approx(20 * math.log10(obj['K']), abs=0.01)


def test_cli_identify_beta_and_cgm(sim_csv):
    proc = _identify(str(sim_csv), '--json', '--fit-beta', 'adult#003')
    assert proc.returncode == 0, proc.stderr
    obj = json.loads(proc.stdout)
    assert obj['beta'] == pytest.approx(0.1016, rel=0.01)
    proc = _identify(str(sim_csv), '--glucose', 'cgm_mgdl')
    assert proc.returncode == 0, proc.stderr
    # The held CGM column is reduced to its 5-min samples: 60, 65, ..., 105.
    assert proc.stdout.splitlines()[1].split()[-1] == '10'


def test_cli_identify_errors(sim_csv, tmp_path):
    cut = tmp_path / 'cut.csv'
    cut.write_text('\n'.join(','.join(line.split(',')[:3])
                             for line in sim_csv.read_text().splitlines()) + '\n')
    proc = _identify(str(cut))
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f't1d-ap identify: error: {cut}: missing column(s) hr_bpm (header: '
        'patient,t_min,bg_mgdl)']
    proc = _identify(str(sim_csv), '--window', '60:62')
    assert proc.returncode == 2 and 'too few glucose samples' in proc.stderr
    proc = _identify(str(sim_csv), '--tau-grid', '0:30')
    assert proc.returncode == 2 and 'MIN:MAX:STEP' in proc.stderr


@pytest.fixture(scope='module')
def trial_bag(tmp_path_factory):
    """A real lockstep trial's bag: adult#003, the paper's control arm cut to 150 min (exercise
    at +52 bpm over 60-105 min, the meal at 135), the sensor without noise."""
    from dataclasses import replace

    from t1d_ap.scenario import load_scenario
    from t1d_ap.trial import run_trial
    scenario = load_scenario(Path(__file__).resolve().parents[1] / 'scenarios'
                             / 'paper_control.yaml')
    scenario = replace(scenario, duration_min=150,
                       sensor={**scenario.sensor, 'noise': False})
    return run_trial(scenario, 'adult#003', tmp_path_factory.mktemp('trial')).bag_path


@pytest.mark.ros
@pytest.mark.slow
def test_cli_identify_on_a_real_trial_bag(trial_bag, sim_csv):
    """`t1d-ap identify BAG` on a trial's own bag (topics /bg, /cgm, /heart_rate).

    The lockstep trial runs the batch simulator's model, so its bg gives the transfer function
    the simulator's CSV gives for the same exercise; the CGM (every 5 min) gives a delay on the
    5-min grid.
    """
    proc = _identify(str(trial_bag), '--json')
    assert proc.returncode == 0, proc.stderr
    from_bag = json.loads(proc.stdout)
    from_csv = json.loads(_identify(str(sim_csv), '--json').stdout)
    assert from_bag['patient'] == 'bag'
    for key in ('K', 'T', 'fit', 'rmse'):
        assert from_bag[key] == pytest.approx(from_csv[key], rel=1e-3), key
    assert from_bag['tau'] == from_csv['tau'] and from_bag['fit'] > 0.9
    proc = _identify(str(trial_bag), '--json', '--glucose', 'cgm_mgdl')
    assert proc.returncode == 0, proc.stderr
    cgm = json.loads(proc.stdout)
    assert cgm['tau'] % 5 == 0 and cgm['fit'] > 0.5
    proc = _identify(str(trial_bag / 'bag.mcap'), '--json')  # the bare file
    assert proc.returncode == 0 and json.loads(proc.stdout)['K'] == from_bag['K'], proc.stderr
