"""Heart-rate driven exercise physiology: the paper's equations, and a bench model for real HR.

Two models act on the UVA/Padova utilisation and production (:mod:`virtual_patient.model`);
both take the same input, ``u_hr = max(0, HR - HR_b)`` in bpm, held over each model step, and
with ``u_hr = 0`` throughout both are exactly the plain UVA/Padova model.

``paper`` -- Jaloli and Cescon, exactly as published::

    Uid = [Vm0 (1 + beta h) + Vmx (1 + gamma theta) X] Gt / [Km0 (1 - eps w) + Gt]
    dh/dt     = -(h - u_hr) / tau_h
    dtheta/dt = -(phi + 1/tau_theta) theta + phi,      phi = u_hr / (1 + u_hr)
    w = 0 before exercise, u_hr during, u_hr(t_end) exp(-kappa (t - t_end)) after

Conventions fixed here where the paper is ambiguous (SPEC section 3):

- ``u_hr = max(0, HR - HR_b)``: phi is singular at u_hr = -1 and a heart rate below rest is not
  exercise.
- kappa is a rate in 1/min (the paper's table prints "[min]"), and t in w is the time since the
  end of exercise; w is carried as a state that equals u_hr while exercising and decays as
  ``dw/dt = -kappa w`` otherwise, which is the paper's piecewise form.
- "During exercise" is an explicit schedule (``--exercise``, scenario bouts) or, for a measured
  heart rate, ``u_hr > threshold_bpm``.
- ``Km0 (1 - eps w)`` must stay positive (eps w = 1 at w = 100 bpm with eps = 0.01): the factor is
  saturated at ``km0_factor_min`` and the simulator counts the minutes where that happened.
- HR_b, the resting heart rate, is a patient parameter (default 70 bpm).

What the paper's equations do with a measured heart rate: phi = u/(1+u) is 0.75 at 3 bpm, so
resting fluctuation keeps theta near 1 all day; (1 + gamma theta) multiplies X = I - Ib, which is
negative below basal insulin, so exercise *raises* glucose when the pump is suspended; and at
basal insulin theta does nothing. Use it to reproduce the paper, not to test a controller on a
real heart rate.

``bench`` (the default) -- the same two-phase structure rebuilt from the exercise literature so
that rest does not look like exercise, exercise only ever adds glucose disposal, and glucose
recovers after the session. Each term and where it comes from (CALIBRATED / ASSUMED say which
numbers are not taken from a source as they stand):

1. Intensity as heart-rate reserve, ``r = Y / (HR_max - HR_b)`` (Karvonen et al., Ann Med Exp
   Biol Fenn 1957; %HRR tracks %VO2 reserve, Swain & Leutholtz, Med Sci Sports Exerc 1997),
   ``HR_max = 208 - 0.7 age`` (Tanaka, Monahan & Seals, J Am Coll Cardiol 2001;37:153), with Y
   Breton's low-passed deviation ``dY/dt = (u_hr - Y) / 5 min`` (Breton, J Diabetes Sci Technol
   2008;2:169; T_HR = 5 min in Dalla Man, Breton & Cobelli, J Diabetes Sci Technol 2009;3:56).
2. Activation ``a = r^n / (r^n + r50^n)``: Breton's Hill function of the heart-rate deviation,
   exponent n = 4 taken from Breton 2008 / Dalla Man 2009; the half-activation is put on the
   reserve at r50 = 0.30, the ACSM boundary below which activity is "very light" (ACSM's
   Guidelines for Exercise Testing and Prescription, 10th ed.: < 30 % HRR), instead of Breton's
   0.1 HR_b (7 bpm), which a resting HR_b + N(0, 3 bpm) or an HR_b wrong by 5 bpm reaches.
   a(5 bpm) ~ 3e-4; a(+52 bpm, the paper's session) ~ 0.8. The activation of Y at the start of a
   model step is held over the step.
3. Contraction-mediated (insulin-independent) uptake: the paper's ``Vm0 (1 + beta h)`` and
   ``Km0 (1 - eps w)`` with its tau_h and kappa, driven by the activated deviation ``a u_hr``
   (h and w both first-order lags of it). Non-insulin-mediated uptake is limited to the
   exercise period (Nguyen et al., Am J Physiol Endocrinol Metab 2021;320:E425). The Km0 factor
   acts on the Vm0 part only, so a below-basal (negative) Vmx X is never amplified. The paper's
   beta and eps were fitted with the ungated u_hr at its session; both are divided by a at that
   session (+52 bpm) and beta is multiplied by ``bench_uptake_scale`` = 2.55, the gross over net
   uptake (part of it is met by the liver, item 5), CALIBRATED so that the ten adults' median
   drop over the paper's session at 125 mg/dL equals the paper model's (39.7 mg/dL).
4. Insulin sensitivity acting on insulin above zero: ``s Vm0 (X + Ib)^+ / Ib`` added to the
   utilisation, with the exercise-dose state ``ds/dt = A a u_hr - s / tau_theta``. The form
   ``A Z W Vmx (X + Ib)`` -- a sensitivity rise proportional to the heart-rate dose, multiplying
   total insulin action -- is Dalla Man et al. 2009 (A = 3e-4 per bpm min, W the integral of
   HR - HR_b); insulin-mediated uptake rising during exercise and for hours after is Nguyen et
   al. 2021; tau_theta = 180 min is the paper's. The term is scaled to the patient's basal
   utilisation Vm0 instead of Vmx Ib (2-12 mg/kg/min in the simglucose tables against Vm0 2-9),
   which with A unchanged is Dalla Man's form for the adults' median Vmx Ib / Vm0 = 1.0. It is
   >= 0 for any insulin, so a suspended pump gets less, never negative, exercise uptake.
5. Post-exercise recovery through endogenous glucose production. The liver answers the
   contraction-mediated uptake with a delay (Romeres et al., Diabetes 2020;69(Suppl 1):691-P:
   the exercise effect on EGP is "delayed and insulin mediated"; the lagged hepatic output of
   Roy & Parker, J Diabetes Sci Technol 2007;1:338): ``EGP += f_I (rho m4 + s_b)``, m4 the
   contraction uptake through 4 first-order stages of tau_e = 18.3 min, s_b the sensitivity
   uptake at up to basal insulin (fasting glucose holds at basal insulin; what insulin above
   basal adds is not compensated -- the late post-exercise effect on a meal bolus). f_I =
   clip(1 - (Id/Ib - 1)/2, 0, 1), the blunting by insulin (Romeres et al., Diabetes Care
   2020;43:2176: hyperinsulinaemia blunts the exercise EGP rise in T1D; the linear fall to 0 at 3x
   basal, ours, follows El Youssef et al., Diabetes Care 2014;37:3054). tau_e is CALIBRATED so
   that over a 45-min moderate session the EGP rise is 13 % of the uptake rise (Nguyen et al.
   2021: AUC_EGP 1.66 against AUC_Rd 12.45), for the idealised uptake ramp 1 - e^{-t/10 min}
   (in the model, with the Y lag, it comes out at ~17 %); 4 stages ASSUMED (a delay sharper than
   one lag); rho = 3 CALIBRATED on the paper's statement that its patients' glucose returned
   "almost to its pre-activity value within 30 minutes from the end of the session" (median
   recovery 83 % at 30 min). The rise can never take plasma glucose above GP0, the same glucose
   subsystem integrated without exercise (two shadow states): ``EGP_ex <= 0.5/min (GP0 - Gp)^+``.
   With every other exercise term only adding uptake, this makes "exercise never raises BG
   against the same inputs without exercise" a comparison theorem for the cooperative
   (Gp, Gt) system, not a tuning outcome. What it costs: post-exercise EGP rises by a median
   ~4 mg/kg/min (more for the patients with the paper's largest betas), more than measured in T1D.

Within one model step u_hr is held constant (zero-order hold), so h, theta/s and w have exact
exponential solutions (:func:`exercise_decayed`, :func:`bench_exercise_decayed`, from the decay
factors of the elapsed time); the integrator (:mod:`virtual_patient.model`) uses them for every
Runge-Kutta stage instead of integrating these states numerically (bench: Y as well).
The hepatic stages m1..m4 and the shadow glucose depend on glucose and are integrated with the
other states.
"""

from __future__ import annotations

from dataclasses import dataclass

# Paper, table "Parameter beta": patients 1..9 (bpm^-1). The printed median 0.0046 is a typo for
# 0.0446 (the median of the nine values); every patient beyond the nine takes that median.
PAPER_BETA_PER_BPM = (0.0143, 0.0566, 0.1016, 0.0173, 0.0144, 0.0149, 0.1655, 0.0521, 0.0446)
MEDIAN_BETA_PER_BPM = 0.0446
#: The heart-rate rise of the paper's session (its beta was fitted on it), bpm.
PAPER_SESSION_RISE_BPM = 52.0

#: Exercise models, by name; the default first.
EXERCISE_MODELS = ('bench', 'paper')
DEFAULT_EXERCISE_MODEL = 'bench'
#: The code the model's parameter row carries (``P.EX_MODEL``).
MODEL_CODE = {'paper': 0.0, 'bench': 1.0}


def paper_beta(group: str, number: int) -> float:
    """Return beta (1/bpm) for a population patient: ``adult#00i`` takes the paper's patient i."""
    if group == 'adult' and 1 <= number <= len(PAPER_BETA_PER_BPM):
        return PAPER_BETA_PER_BPM[number - 1]
    return MEDIAN_BETA_PER_BPM


def hr_max_tanaka(age_years: float) -> float:
    """Return the age-predicted maximal heart rate 208 - 0.7 age, bpm (Tanaka et al. 2001)."""
    return 208.0 - 0.7 * float(age_years)


def check_exercise_model(name: str) -> str:
    """Return ``name`` if it is an exercise model, else raise ValueError naming the choices."""
    if name not in EXERCISE_MODELS:
        raise ValueError(f'exercise model {name!r} is not one of {", ".join(EXERCISE_MODELS)}')
    return name


@dataclass(frozen=True)
class ExerciseParams:
    """Exercise-model parameters of one patient (nominal values: the paper's table; bench: above).

    Attributes
    ----------
    beta_per_bpm : float
        Gain of h on insulin-independent utilisation Vm0, 1/bpm.
    gamma : float
        Gain of theta on insulin sensitivity Vmx (paper model), dimensionless.
    eps_per_bpm : float
        Gain of w on the Michaelis constant Km0, 1/bpm.
    tau_h_min : float
        Time constant of h, min.
    kappa_per_min : float
        Post-exercise decay rate of w, 1/min.
    tau_theta_min : float
        Time constant of theta's decay (paper) and of the sensitivity state s (bench), min.
    hr_b_bpm : float
        Resting (baseline) heart rate HR_b, bpm.
    threshold_bpm : float
        u_hr above which a measured heart rate counts as exercise (paper model's w), bpm.
    km0_factor_min : float
        Lowest value the factor (1 - eps w) may take, dimensionless (keeps Km0 positive).
    hr_max_bpm : float
        Maximal heart rate, bpm (bench model's heart-rate reserve HR_max - HR_b).
    r50 : float
        Bench: heart-rate reserve fraction of half activation, dimensionless.
    hill_n : float
        Bench: Hill exponent of the activation, dimensionless.
    sens_gain_per_bpm_min : float
        Bench: A, rise of the sensitivity state per bpm-minute of activated exercise.
    rho_egp : float
        Bench: post-exercise EGP rise as a fraction of the contraction-mediated uptake.
    tau_egp_min : float
        Bench: time constant of each stage of the delayed EGP rise, min.
    egp_stages : int
        Bench: number of first-order stages (1-4) of the delayed EGP rise.
    guard_rate_per_min : float
        Bench: fastest rate, 1/min, at which the EGP rise may close the glucose deficit.
    bench_uptake_scale : float
        Bench: gross over net contraction-mediated uptake, multiplies beta, dimensionless.
    tau_y_min : float
        Bench: time constant of the low-passed deviation Y the activation reads, min.
    """

    beta_per_bpm: float = MEDIAN_BETA_PER_BPM
    gamma: float = 1.2
    eps_per_bpm: float = 0.01
    tau_h_min: float = 10.0
    kappa_per_min: float = 0.1151
    tau_theta_min: float = 180.0
    hr_b_bpm: float = 70.0
    threshold_bpm: float = 10.0
    km0_factor_min: float = 0.1
    hr_max_bpm: float = 180.0
    r50: float = 0.30
    hill_n: float = 4.0
    sens_gain_per_bpm_min: float = 3.0e-4
    rho_egp: float = 3.0
    tau_egp_min: float = 18.3
    egp_stages: int = 4
    guard_rate_per_min: float = 0.5
    bench_uptake_scale: float = 2.55
    tau_y_min: float = 5.0

    @property
    def hr_reserve_bpm(self) -> float:
        """Return the heart-rate reserve HR_max - HR_b, bpm (at least 20 bpm)."""
        return max(self.hr_max_bpm - self.hr_b_bpm, 20.0)


def u_hr_from_hr(hr_bpm, hr_b_bpm):
    """Return the exercise input u_hr = max(0, HR - HR_b), bpm (scalars or numpy arrays)."""
    diff = hr_bpm - hr_b_bpm
    return diff * (diff > 0)


def activation(u_hr, hr_reserve_bpm, r50, hill_n):
    """Return the bench activation a in [0, 1] of u_hr (bpm) on a reserve (bpm); numba-safe."""
    if u_hr <= 0.0:
        return 0.0
    x = (u_hr / hr_reserve_bpm) / r50
    xn = x ** hill_n
    return xn / (1.0 + xn)


def theta_rate(u_hr, tau_theta):
    """Return the paper's (phi, rate) of theta for u_hr (bpm): phi = u/(1+u), 1/min."""
    phi = u_hr / (1.0 + u_hr)
    return phi, phi + 1.0 / tau_theta


def exercise_decayed(h0, theta0, w0, u_hr, exercising, phi, rate, eh, eth, ew):
    """Return the paper's (h, theta, w) from the decay factors of an elapsed time s.

    ``eh = exp(-s / tau_h)``, ``eth = exp(-rate s)`` (:func:`theta_rate`), ``ew = exp(-kappa
    s)``: the batch kernel tabulates the factors that do not depend on u_hr once per patient.
    """
    h = u_hr + (h0 - u_hr) * eh
    theta_inf = phi / rate
    theta = theta_inf + (theta0 - theta_inf) * eth
    w = u_hr if exercising > 0.5 else w0 * ew
    return h, theta, w


def bench_exercise_decayed(h0, sens0, w0, ua, gain, tau_s, eh, es, ew):
    """Return the bench (h, s, w) from the decay factors of an elapsed time s (all tabulable).

    ``eh = exp(-s / tau_h)``, ``es = exp(-s / tau_s)``, ``ew = exp(-kappa s)``.
    """
    h = ua + (h0 - ua) * eh
    s_inf = gain * ua * tau_s
    sens = s_inf + (sens0 - s_inf) * es
    w = ua + (w0 - ua) * ew
    return h, sens, w
