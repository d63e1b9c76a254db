"""The page ``paper.md``: our numbers beside the paper's, the figures, and the differences."""

from __future__ import annotations

import math

import numpy as np
from scipy.stats import spearmanr

from t1d_ap.paper.fasting import FASTING_BG_MGDL
from t1d_ap.paper.identification import LONG_STEP_MIN, TF_VARIANTS
from t1d_ap.paper.published import PAPER_TF_ESTIMATES
from t1d_ap.paper.results import FILES, Reproduction
from t1d_ap.paper.stats import _summary, median_iqr
from t1d_ap.paper.tables import _tf_by
from virtual_patient.exercise import MEDIAN_BETA_PER_BPM


def _med(values) -> float:
    return median_iqr(values)[0]


def render_markdown(rep: Reproduction, tables: dict) -> str:
    """Return ``paper.md``: our numbers beside the paper's, the figures, and the differences.

    Parameters
    ----------
    rep : Reproduction
        The results.
    tables : dict
        The markdown tables (``params``, ``beta``, ``estimates``, ``accuracy``, ``tf_summary``,
        ``arms``, ``steady``).

    Returns
    -------
    str
        The page.
    """
    st, no_exercise = rep.states, rep.no_exercise
    # The last stage: reproduce() has computed both by now.
    assert st is not None and no_exercise is not None, 'render after every stage has run'
    ex = st.params
    d = int(st.duration_min)
    h_end = float(st.h_bpm[d])
    th_end = float(st.theta[d])
    th_5h = float(st.theta[-1])
    h_2h = float(st.h_bpm[d + 120]) if d + 120 < len(st.h_bpm) else float('nan')
    w_half = math.log(2.0) / ex.kappa_per_min
    s = {x['arm']: x for x in rep.summaries}
    ctl = s['control']
    ctl_mt = ctl['median_trace']
    start, end = ctl['exercise_min']
    meal = ctl['meal_min']
    ctl_bg = rep.arms['control'].bg_mgdl
    med_trace = np.median(ctl_bg, axis=0)
    recover_30 = float(med_trace[min(end + 30, len(med_trace) - 1)])
    noex = np.median(no_exercise.bg_mgdl, axis=0)
    by = _tf_by(rep.tf_rows)
    names = [x.patient for x in rep.steady]

    def variant(v):
        return [by[(v, n)] for n in names]

    def med(v, attr):
        return _med([getattr(r, attr) for r in variant(v)])

    n_bound = {v: sum(r.at_bound for r in variant(v)) for v in TF_VARIANTS}
    paper_slope = [K / T for _, K, T in PAPER_TF_ESTIMATES.values()]
    slope_bg = [r.slope for r in variant('bg45')]
    br = s['basal_reduction']
    diff_meal = _med(br['per_patient']['bg_meal']) - _med(ctl['per_patient']['bg_meal'])
    diff_end_ex = (_med(br['per_patient']['bg_end_exercise'])
                   - _med(ctl['per_patient']['bg_end_exercise']))
    diff_end = _med(br['per_patient']['bg_end']) - _med(ctl['per_patient']['bg_end'])
    diff_trace = np.median(rep.arms['basal_reduction'].bg_mgdl, axis=0) - med_trace
    diff_at = int(np.argmax(diff_trace))
    betas = rep.beta_rows
    beta_err = max(abs(r.beta_bg - r.model_beta) for r in betas)
    cgm_ratio = _med([r.beta_cgm / r.model_beta for r in betas])
    noisy_at_bound = sum(r.beta_cgm_noisy >= 0.5 * (1 - 1e-6) for r in betas)
    ss = rep.steady
    fasting = ss[0].bg_mgdl
    # The control arm is at rest until exercise: how far its BG moved measures the steady state.
    drift = float(np.max(np.abs(ctl_bg[:, :start + 1] - fasting)))
    drops = np.asarray(ctl['per_patient']['drop'])
    order = np.argsort(drops)
    beta_of = {r.patient: r.model_beta for r in betas}
    rho = float(spearmanr([beta_of[n] for n in ctl['patients']], drops).statistic)
    rescue = {k: s[k] for k in ('dextrose', 'glucagon')}
    sb = {x['arm']: x for x in rep.summaries_bench}
    bctl_mt = sb['control']['median_trace']

    def _recovered(summary):
        pp = summary['per_patient']
        return _med([(b30 - be) / dr for b30, be, dr in
                     zip(pp['bg_end_plus_30'], pp['bg_end_exercise'], pp['drop']) if dr > 0])

    paper_rec = _recovered(ctl)
    bench_rec = _recovered(sb['control'])
    bdiff_end_ex = (_med(sb['basal_reduction']['per_patient']['bg_end_exercise'])
                    - _med(sb['control']['per_patient']['bg_end_exercise']))
    bdiff_meal = (_med(sb['basal_reduction']['per_patient']['bg_meal'])
                  - _med(sb['control']['per_patient']['bg_meal']))
    gb = [x.own_gb_mgdl for x in ss]
    lines: list[str] = []
    add = lines.append
    add('# The paper reproduced in silico\n')
    add('Jaloli & Cescon, *Modeling Physical Activity Impact on Glucose Dynamics in People with '
        'Type 1 Diabetes for a Fully Automated Artificial Pancreas*: every in-silico result, '
        'redone with this code (`t1d-ap paper`). The paper compares simulated with clinical '
        'data; the clinical data (NCT02660242) are not public, so only the simulated side can '
        'be redone, and the comparison below is with the numbers the paper prints.\n')
    add('## Set-up\n')
    add('- Population: the 10 virtual adults (UVA/Padova parameters from simglucose), '
        '`adult#00i` with the paper\'s beta of patient i (i = 1..9), `adult#010` with the '
        f'median {MEDIAN_BETA_PER_BPM:g} 1/bpm.')
    add('- Start: as in the paper, every simulation starts at the same fasting BG, '
        f'{fasting:g} mg/dL (the paper\'s: {FASTING_BG_MGDL:g}). The adults\' own basal '
        'steady states are at Gb = '
        f'{min(gb):.1f}-{max(gb):.1f} mg/dL, so each one was moved to the steady state at '
        f'{fasting:g} mg/dL: the constant basal insulin that makes Gp/Vg = {fasting:g} mg/dL an '
        'equilibrium was solved for (Brent\'s method on the closed-form UVA/Padova steady state; '
        'the parameters, including Ib, are unchanged). The basal it takes is '
        f'{min(x.basal_u_per_h for x in ss):.3f}-{max(x.basal_u_per_h for x in ss):.3f} U/h '
        f'(own basal {min(x.own_basal_u_per_h for x in ss):.3f}-'
        f'{max(x.own_basal_u_per_h for x in ss):.3f} U/h). Over the 60 min of rest before '
        f'exercise the control arm\'s BG moves by at most {drift:.1e} mg/dL (the test suite '
        'requires < 1e-3 mg/dL).')
    add('- Protocol (the shipped `scenarios/paper_*.yaml`): 1 h rest, 45 min of exercise as a '
        f'heart-rate step of +52 bpm (minutes {start}-{end}), 30 min rest, a 47 g meal at minute '
        f'{meal} with a carbs/CR bolus 5 min before, 2.5 h after; open loop at the '
        f'{fasting:g} mg/dL basal. As registered (NCT02660242): strategy 1 cuts the basal by '
        '50 % from 60 min before exercise to its end; strategy 2 gives 20 g of glucose tablets '
        'at minutes 55 and 90, absorbed as fast-acting glucose (two compartments, t_max 15 min, '
        'not the mixed-meal stomach); strategy 3 gives 150 ug glucagon sc at minute 55 (action '
        'saturating with dose and falling with insulin).')
    add('- Two exercise models. `paper`: the published equations, which every figure, table and '
        'closed-form check of the paper below uses. `bench` (the default of the simulator and '
        'the nodes): the model for controller testing with measured heart rates '
        '(`virtual_patient/exercise.py`), drawn beside the paper\'s in every arm figure and '
        'tabulated separately. Where a number below does not name a model it is the paper\'s.')
    add('- Glucose is plasma BG (Gp/Vg) unless said otherwise; "CGM" is the subcutaneous glucose '
        'sampled every 5 min, noise-free unless marked noisy (GuardianRT noise, seed 1).\n')
    add(tables['steady'])

    add('## Exercise model: h, theta, w\n')
    add('![h, theta and w for a 52 bpm step of 45 min](fig_exercise_states.png)\n')
    add(f'The paper\'s figure: a {st.rise_bpm:g} bpm step for {d} min with beta = '
        f'{ex.beta_per_bpm:g} 1/bpm, drawn over 5 h. h reaches {h_end:.2f} bpm at the end of '
        f'exercise (52 (1 - e^-4.5)) and is {h_2h:.2g} bpm 2 h later ("negligible after 2 '
        f'hours"); theta reaches {th_end:.3f} (it rises with rate phi + 1/tau_theta, about 1 per '
        f'min, "very rapidly") and decays with tau_theta = {ex.tau_theta_min:g} min to '
        f'{th_5h:.3f} at 5 h; w is u_hr during exercise and halves every {w_half:.1f} min after. '
        f'At the peak, Vm0 is multiplied by {1 + ex.beta_per_bpm * h_end:.2f}, Vmx by '
        f'{1 + ex.gamma * th_end:.2f} and Km0 by {1 - ex.eps_per_bpm * st.rise_bpm:.2f}. The '
        'data of the figure are in `fig_exercise_states.csv`; the tests check them against the '
        'closed forms.\n')
    add('### Table: exercise-model parameters\n')
    add(tables['params'])
    add('Same values. Two units differ from the paper\'s table: epsilon multiplies w in bpm, so '
        'it is in 1/bpm, and kappa is a rate (w = u_hr(t_end) e^{-kappa t}), so 1/min, not '
        '"[min]". HR_b, the threshold and the floor of 1 - eps w are conventions of this code '
        'the paper does not need (it simulates steps).\n')

    add('## The clinical arms (population median and 25th-75th percentiles, 10 adults)\n')
    for arm in rep.arms.values():
        add(f'### {arm.arm.title}\n')
        add(f'![{arm.arm.title}]({arm.arm.figure})\n')
    add('### Numeric summary: median (25th, 75th percentile) over the 10 adults\n')
    add('The drop during exercise is BG at its start minus BG at its end (positive: a fall); '
        'the nadir is the lowest BG from the start of exercise to the meal.\n')
    add(tables['arms'])
    add(f'Control arm, paper model, median trace: {ctl["median_trace_start"]:.1f} mg/dL at '
        'the start, '
        f'{ctl_mt["bg_start"]:.1f} at exercise start, {ctl_mt["bg_end_exercise"]:.1f} at its '
        f'end, nadir {ctl_mt["nadir"]:.1f} mg/dL at minute {ctl_mt["nadir_time"]:.0f} '
        f'({ctl_mt["nadir_time"] - end:.0f} min after the end of exercise), '
        f'{recover_30:.1f} mg/dL 30 min after the end, {ctl_mt["bg_end"]:.1f} mg/dL at the end. '
        f'Without the exercise model the same protocol stays at {noex[meal]:.1f} mg/dL until '
        f'the meal. Bench model: drop {bctl_mt["drop"]:.1f} mg/dL, '
        f'{bctl_mt["bg_end_exercise"]:.1f} at the end of exercise, nadir {bctl_mt["nadir"]:.1f} '
        f'mg/dL at minute {bctl_mt["nadir_time"]:.0f}, {bctl_mt["bg_end_plus_30"]:.1f} mg/dL 30 '
        'min after the end.\n')
    add('What the paper reports for these arms is qualitative (its figure compares medians and '
        'bands with the clinical data): the model follows the data during exercise and captures '
        'the nadir; the real patients return almost to their pre-exercise glucose within 30 '
        'min of the end while the model recovers with a lag; after the meal simulated and real '
        'data agree. What we measured with the paper\'s equations: no recovery at all before '
        f'the meal. BG keeps falling for {ctl_mt["nadir_time"] - end:.0f} min after exercise '
        f'(h and w decay over 10-20 min) and 30 min after the end it is {recover_30:.1f} mg/dL, '
        f'{ctl_mt["bg_end_exercise"] - recover_30:+.1f} mg/dL from its value at the end of '
        f'exercise ({paper_rec:.0%} of the drop recovered, median over the adults), '
        f'{ctl_mt["bg_start"] - recover_30:.0f} mg/dL below its pre-exercise value. The bench '
        f'model recovers {bench_rec:.0%} of its drop in those 30 min: its delayed hepatic '
        'response was calibrated on exactly this statement of the paper, so the agreement is '
        'by construction, not a validation.\n')

    add('## beta per patient\n')
    add(tables['beta'])
    add(f'The paper\'s PEM (simulate the full model from {fasting:g} mg/dL with a candidate '
        'beta, minimise the mean squared error to the glucose over the session) returns the '
        f'beta the simulation used from the plasma BG (largest error {beta_err:.1e} 1/bpm). '
        'This "consistency" check recovers its own input -- the observations are the output of '
        'the very model and beta being fitted -- so it tests the code of the fit, not the '
        'paper\'s estimates. Fitted to the CGM signal instead, which lags plasma glucose '
        '(subcutaneous compartment), it underestimates beta: median ratio '
        f'{cgm_ratio:.2f} of the true value from noise-free CGM, and with CGM noise the '
        f'estimates scatter widely ({noisy_at_bound} at the upper bound 0.5). The paper fitted '
        'its patients\' glucose with a model started at 125 mg/dL; if that glucose was CGM, its '
        'betas carry the same lag bias. The paper prints the median as 0.0046; the median of '
        'its nine values is 0.0446 (a typo), the quartiles match its MATLAB prctile.\n')

    add('## Transfer function G(s) = -K e^{-s tau} / (T s + 1)\n')
    add('The paper identified K, T (PEM) with tau chosen by eye, from each patient\'s glucose '
        'over the 45-min session, for a step of amplitude max(HR - HR_b). Ours: the same PEM on '
        'the exact discretisation, tau searched on a grid (0-30 min, in steps of the sample '
        'period), on our simulated data in three variants:\n')
    for v, (title, desc) in TF_VARIANTS.items():
        add(f'- `{v}` ({title}): {desc}.')
    add('\nPairing: paper patient i is listed beside `adult#00i` because that adult carries its '
        'beta; the virtual adults are not the paper\'s patients, so compare distributions '
        'rather than rows. `*`: K and T ran to a bound of the search (T = 5000 min or K = 100), '
        'so only the slope K/T is identified.\n')
    add('### Table: transfer-function estimates (tau min, K mg/dL/bpm, T min)\n')
    add(tables['estimates'])
    add('### Table: accuracy (FIT, RMSE mg/dL), the paper\'s definitions\n')
    add(tables['accuracy'])
    add('### Summary: median (25th, 75th percentile), MATLAB prctile as in the paper\n')
    add(tables['tf_summary'])
    add('### Bode diagrams\n')
    add('![Bode diagrams](fig_bode.png)\n')

    add('## Where we differ from the paper, and why\n')
    add(f'1. **K and T are not identifiable from a 45-min session.** Over the session the '
        'model\'s glucose falls almost linearly, so the PEM cost has a valley along K/T = '
        f'slope: K and T run together to a bound of the search (T = 5000 min or K = 100 '
        f'mg/dL/bpm) for {n_bound["bg45"]} of 10 adults from BG and {n_bound["cgm45"]} of 10 '
        'from CGM, and where they stay inside the bounds they are poorly determined (T '
        f'{_summary("T", [r.T_min for r in variant("bg45")])} min from BG). What is identified '
        'is the '
        f'initial slope K/T: median {_med(slope_bg):.4f} mg/dL/min per bpm from BG against '
        f'{_med(paper_slope):.4f} in the paper\'s table, the same order. The paper\'s T of '
        '535-652 min for three patients (over ten times the session) look like the same valley. A '
        f'{LONG_STEP_MIN}-min step identifies both for every adult ({n_bound["bg240"]} at a '
        f'bound): K {_summary("K", [r.K_mgdl_per_bpm for r in variant("bg240")])} mg/dL/bpm, T '
        f'{_summary("T", [r.T_min for r in variant("bg240")])} min, within the paper\'s ranges '
        '(K 0.73-5.58, T 22.7-652) but much less spread in K.')
    add(f'2. **tau depends on the signal and its sampling.** The model\'s plasma BG responds '
        f'after a median {med("bg45", "tau_min"):g} min (the 10-min lag of h makes the onset '
        'gradual; a delay absorbs it). The CGM adds the subcutaneous lag and samples every '
        f'5 min, so its tau (a multiple of 5) is a median {med("cgm45", "tau_min"):g} min: the '
        'paper\'s 10 and 15 min, read by eye from CGM traces.')
    add(f'3. **FIT and RMSE.** Our noise-free data give FIT {med("bg45", "fit"):.3f} and RMSE '
        f'{med("bg45", "rmse_mgdl"):.2f} mg/dL (BG) and {med("cgm45", "fit"):.3f} and '
        f'{med("cgm45", "rmse_mgdl"):.2f} mg/dL (CGM); the paper\'s, from real CGM with noise '
        'and unmodelled disturbances, median 0.8775 and 1.8981 mg/dL, up to 10.27 mg/dL. A '
        'first-order model fits the model\'s 45-min response closely, so our FIT is higher and '
        'our RMSE lower.')
    add('4. **The model versus real patients.** The virtual adults are UVA/Padova parameter '
        'sets, not the paper\'s nine subjects; the paper\'s betas were fitted to its patients '
        'and are reused here on other physiologies, so per-patient glucose drops (table above) '
        'and transfer functions need not match row by row. The spread of the drop follows beta '
        f'(Spearman rank correlation {rho:.2f}), high by construction: beta is the only '
        'per-patient exercise parameter and the drop grows with it. '
        f'{ctl["patients"][order[-1]]} (beta '
        f'{beta_of[ctl["patients"][order[-1]]]:g}) falls most, {drops[order[-1]]:.1f} mg/dL in '
        f'the session, {ctl["patients"][order[0]]} (beta {beta_of[ctl["patients"][order[0]]]:g})'
        f' least, {drops[order[0]]:.1f} mg/dL.')
    add(f'5. **Starting BG.** All our simulations start at {fasting:g} mg/dL, as the paper\'s '
        'did; the clinical data start between about 100 and 140 mg/dL, which is why the '
        'paper\'s measured bands are wide before exercise and ours are a line.')
    add(f'6. **Strategy 1 changes the exercise itself little.** Cutting the basal by 50 % '
        f'from 60 min before to the end of exercise changes the median BG at its end by '
        f'{diff_end_ex:+.1f} mg/dL, '
        f'at the meal by {diff_meal:+.1f} mg/dL and at the end by {diff_end:+.1f} mg/dL; the '
        f'median traces differ most, by {diff_trace[diff_at]:+.1f} mg/dL, at minute {diff_at}, '
        f'{diff_at - end} min after the end of exercise: the cut reaches glucose only through '
        'subcutaneous absorption and the slow insulin action (p2U), so most of it acts late. '
        f'Bench model: {bdiff_end_ex:+.1f} mg/dL at the end of exercise, {bdiff_meal:+.1f} at '
        'the meal. The paper reports the same visual agreement for strategy 1 as for the '
        'control arm, and no number.')
    dx, gl = (rescue[k]['per_patient'] for k in ('dextrose', 'glucagon'))
    add('7. **Strategies 2 and 3** are not in the paper\'s results (it simulated control and '
        'strategy 1); they are here with the same protocol: glucose tablets as fast-acting '
        'glucose, glucagon through the sc glucagon module of this code (its action saturating '
        'with dose and falling with insulin, calibrated to the 150 ug G-Pen Mini data only). '
        'Paper model, median BG at the end of exercise: control '
        f'{_med(ctl["per_patient"]["bg_end_exercise"]):.1f}, dextrose '
        f'{_med(dx["bg_end_exercise"]):.1f}, glucagon {_med(gl["bg_end_exercise"]):.1f} mg/dL; '
        f'patients under 70 mg/dL: {ctl["below_70"]}, {rescue["dextrose"]["below_70"]}, '
        f'{rescue["glucagon"]["below_70"]}. The price is the meal: the median peak after it is '
        f'{_med(ctl["per_patient"]["peak_after_meal"]):.0f} (control), '
        f'{_med(dx["peak_after_meal"]):.0f} (dextrose) and {_med(gl["peak_after_meal"]):.0f} '
        '(glucagon) mg/dL, because the bolus is the same carbs/CR in every arm.')
    add('8. **No clinical traces.** The paper\'s green (measured) medians and bands cannot be '
        'drawn; in our arm figures the two bands are the paper\'s exercise model and the bench '
        'model on the same protocol. The trial\'s published per-arm outcomes were held out: '
        'nothing here is fitted to them.\n')
    add('## Files\n')
    add('Figures: ' + ', '.join(f'`{f}`' for f in FILES if f.endswith('.png')) + '. Tables (CSV '
        'and markdown): ' + ', '.join(f'`{f}`' for f in FILES if f.startswith('table_')
                                      and f.endswith('.csv')) + '. Data: '
        '`fig_exercise_states.csv`, `bode.csv`, `summary.json`.\n')
    if rep.warnings:
        add('Model warnings: ' + '; '.join(rep.warnings) + '\n')
    return '\n'.join(lines)
