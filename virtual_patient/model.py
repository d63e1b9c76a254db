"""The UVA/Padova T1D model (Dalla Man 2007) with the heart-rate exercise extensions.

One implementation serves the batch simulator and the ROS node: :func:`advance` integrates one
patient over one interval during which the inputs are held constant (zero-order hold), and
:func:`simulate_batch` runs many patients over many such intervals in one compiled call. The
exercise model (``paper`` or ``bench``, :mod:`virtual_patient.exercise`) is a column of the
parameter row (``P.EX_MODEL``), so both run through the same compiled code.

States (:class:`S`) follow simglucose's order for the 13 UVA/Padova states, then the exercise
states h, theta, w (bench: h, s, w), then the subcutaneous glucagon states, then the bench
model's exercise EGP state m and the two oral-dextrose compartments. Masses are per kg of body
weight: glucose mg/kg, insulin pmol/kg; the gut compartments in mg. Inputs (:class:`U`) are per
minute.

Oral dextrose does not go through the mixed-meal stomach: it is absorbed through two
compartments in series (Hovorka et al., Physiol Meas 2004;25:905) with time-to-peak
``DEXTROSE_TMAX_MIN`` (:mod:`virtual_patient.params`), Ra = f Qdex2 / (t_max BW).

Numerics: the exercise states h, theta/s, w have exact solutions under a constant u_hr
(:func:`virtual_patient.exercise.exercise_decayed`,
:func:`~virtual_patient.exercise.bench_exercise_decayed`),
used at every Runge-Kutta stage; the other states are integrated with classical RK4 with
``n_sub`` sub-steps per interval (default 1 since issue 13, round 4: one 1-min step; the
fastest rate in the population is about 1.2 1/min), and the compartments that cannot be
negative are clamped at 0 after each sub-step (:data:`_CLAMPED`; the derivative's cut alone
left plasma glucose at a step-size-dependent floor below 0, -0.16 mg/dL at one sub-step). One
sub-step stays within 0.06 mg/dL of the v1 kernel's four (the integration before issue 13) on
the validation scenarios (``test/test_batch_kernel.py``).

Layout (issue 13, round 2): patients are integrated :data:`LANES` at a time in a block, one
flat array whose rows are a state, parameter or input across the block's patients (structure
of arrays), so every loop of :func:`rhs` runs over patients and LLVM compiles it to SIMD
instructions. What that needs, and why the code looks as it does: constant row offsets (a
flat array; a 2-D one does not vectorise), a lane count the compiler cannot see (a loop of
constant length is unrolled first and stays scalar), branch-free lane bodies (parameters loaded
before a test, Python's max/min written as comparisons, numpy's error model), and
:func:`fast_tanh` instead of ``math.tanh`` (this numba has no vector libm). The session
(:func:`advance`) steps a block of copies of its patient, so batch and session run the same
instructions. :func:`advance_v1` and :func:`simulate_batch_v1` keep the kernel from before
issue 13 (scalar, its own copy of the equations, ``_rhs_v1``) as the benchmark's baseline; the
tests hold today's kernel to it within rounding.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from enum import IntEnum
from typing import Any

import numba
import numpy as np
from numba import types
from numba.extending import intrinsic

from virtual_patient.exercise import (
    activation, bench_exercise_decayed, DEFAULT_EXERCISE_MODEL, exercise_decayed, theta_rate)
from virtual_patient.glucagon import (
    egp_glucagon_term, glucagon_derivatives, hepatic_insulin_factor)
from virtual_patient.params import (
    initial_state_table, model_parameters, N_PARAMS, N_TABLE_STATES, P, Patient, PMOL_PER_U)

DEFAULT_SUBSTEPS = 1
# The glucagon and exercise modules are plain Python (scalar arithmetic), so that a process that
# does not step the model (the controller, the orchestrator) never imports numba (about 0.8 s);
# compile them into the right-hand side
# (numpy's error model: a division by zero gives inf, not a branch that stops vectorisation),
# and as it was into the kept v1 kernel.
_glucagon_rhs = numba.njit(inline='always', error_model='numpy')(glucagon_derivatives)
_glucagon_egp = numba.njit(inline='always', error_model='numpy')(egp_glucagon_term)
_hepatic_insulin = numba.njit(inline='always', error_model='numpy')(hepatic_insulin_factor)
_activation = numba.njit(inline='always', error_model='numpy')(activation)
_glucagon_rhs_v1 = numba.njit(inline='always')(glucagon_derivatives)
_glucagon_egp_v1 = numba.njit(inline='always')(egp_glucagon_term)
_hepatic_insulin_v1 = numba.njit(inline='always')(hepatic_insulin_factor)
_activation_v1 = numba.njit(inline='always')(activation)
_theta_rate = numba.njit(inline='always')(theta_rate)
_exercise_decayed = numba.njit(inline='always')(exercise_decayed)
_bench_exercise_decayed = numba.njit(inline='always')(bench_exercise_decayed)


class S(IntEnum):
    """State index."""

    QSTO1 = 0   # stomach, solid phase, mg
    QSTO2 = 1   # stomach, liquid phase, mg
    QGUT = 2    # gut, mg
    GP = 3      # plasma glucose, mg/kg
    GT = 4      # tissue glucose, mg/kg
    IP = 5      # plasma insulin, pmol/kg
    X = 6       # insulin action on utilisation, pmol/L
    I1 = 7      # delayed insulin signal, pmol/L
    ID = 8      # delayed insulin action on EGP, pmol/L
    IL = 9      # liver insulin, pmol/kg
    ISC1 = 10   # subcutaneous insulin, first compartment, pmol/kg
    ISC2 = 11   # subcutaneous insulin, second compartment, pmol/kg
    GS = 12     # subcutaneous (sensor) glucose, mg/kg
    H = 13      # exercise: delayed heart-rate signal, bpm
    THETA = 14  # exercise: long-term insulin-sensitivity signal (bench: s), dimensionless
    W = 15      # exercise: Km0 modulation signal, bpm
    HSC1 = 16   # glucagon, subcutaneous compartment 1, ug
    HSC2 = 17   # glucagon, subcutaneous compartment 2, ug
    H_GLU = 18  # plasma glucagon, pg/mL
    XH = 19     # glucagon action on EGP, pg/mL
    QDEX1 = 20  # oral dextrose, first absorption compartment, mg
    QDEX2 = 21  # oral dextrose, second absorption compartment, mg
    MEX1 = 22   # bench exercise: delayed hepatic drive, stage 1 of 4, mg/kg/min
    MEX2 = 23   # bench exercise: stage 2, mg/kg/min
    MEX3 = 24   # bench exercise: stage 3, mg/kg/min
    MEX4 = 25   # bench exercise: stage 4, mg/kg/min
    GP0 = 26    # bench exercise: plasma glucose the same inputs give without exercise, mg/kg
    GT0 = 27    # bench exercise: tissue glucose without exercise, mg/kg
    YHR = 28    # bench exercise: Breton's Y, the heart-rate deviation low-passed, bpm


class U(IntEnum):
    """Input index; every input is held constant over one :func:`advance` interval."""

    CHO = 0         # carbohydrate being eaten, mg/min
    INSULIN = 1     # subcutaneous insulin infusion, U/min
    U_HR = 2        # heart rate above rest, max(0, HR - HR_b), bpm
    EXERCISING = 3  # 1 during exercise (w follows u_hr), 0 otherwise
    MEAL_SIZE = 4   # size D of the meal being eaten / last eaten, mg (gastric emptying)
    GLUCAGON = 5    # subcutaneous glucagon, ug/min
    DEXTROSE = 6    # oral dextrose (fast-acting glucose) being swallowed, mg/min


N_STATES = len(S)
N_INPUTS = len(U)
N_ODE = N_STATES  # exercise slots are overwritten by the exact solution after each stage
_NONNEGATIVE = (int(S.GP), int(S.GT), int(S.IP), int(S.IL), int(S.ISC1), int(S.ISC2), int(S.GS),
                int(S.QDEX1), int(S.QDEX2))
_BENCH_ONLY = tuple(range(int(S.MEX1), int(S.GT0) + 1))
_EXACT = (int(S.H), int(S.THETA), int(S.W), int(S.YHR))
#: States whose derivative is cut to 0 when they are below 0 and falling (an empty compartment
#: cannot lose more): :func:`_step` also clamps them at 0 after each sub-step.
_CLAMPED = (int(S.GP), int(S.GT), int(S.IP), int(S.IL), int(S.ISC1), int(S.ISC2), int(S.GS),
            int(S.QDEX1), int(S.QDEX2), int(S.GP0), int(S.GT0))


def initial_state(patient: Patient) -> np.ndarray:
    """Return the basal steady state of ``patient`` (exercise and glucagon states at rest)."""
    x = np.zeros(N_STATES)
    x[:N_TABLE_STATES] = initial_state_table(patient)
    x[S.HSC1], x[S.HSC2], x[S.H_GLU], x[S.XH] = patient.glucagon.basal_state()
    return sync_shadow(x)


def sync_shadow(x: np.ndarray) -> np.ndarray:
    """Set the no-exercise shadow glucose (GP0, GT0) of a rested state to its glucose; return x.

    A state built by hand (a steady state at another glucose) must pass through this before it
    is simulated with the bench model; the exercise states of ``x`` must be at rest.
    """
    x[..., S.GP0] = x[..., S.GP]
    x[..., S.GT0] = x[..., S.GT]
    return x


def plasma_glucose_mgdl(x: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Return plasma glucose Gp/Vg, mg/dL, for states ``x[..., N_STATES]``."""
    return x[..., S.GP] / p[..., P.VG]


def sensor_glucose_mgdl(x: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Return subcutaneous glucose Gs/Vg, mg/dL (the CGM's noise-free signal)."""
    return x[..., S.GS] / p[..., P.VG]


#: Patients integrated side by side in one block (the lane loops' length: 8 doubles fill two
#: AVX2 or one AVX-512 register). The session steps a block of its patient in every lane.
LANES = 16
# Rows of a block (:func:`_block`), each LANES wide: the right-hand side's state and
# derivative, parameters, inputs, exercise signals (h, theta, w), its scratch (Ra, Uid, extra
# EGP), then the step's state and its four Runge-Kutta slopes.
_ROW_X = 0
_ROW_DX = _ROW_X + N_STATES
_ROW_P = _ROW_DX + N_STATES
_ROW_U = _ROW_P + N_PARAMS
_ROW_SIG = _ROW_U + N_INPUTS
_ROW_SCR = _ROW_SIG + 3
_ROW_Y = _ROW_SCR + 4
_ROW_K = _ROW_Y + N_STATES
_BLOCK_ROWS = _ROW_K + 4 * N_STATES
# The same as offsets into the flat block: B[_PA + P.KMAX * _L + k] is parameter kmax of lane k.
# Plain constant arithmetic, not helper functions: numba's IR inlining of some 200 index calls
# tripled the cold compile.
_L = LANES
_X = _ROW_X * LANES
_DX = _ROW_DX * LANES
_PA = _ROW_P * LANES
_IN = _ROW_U * LANES
_SG = _ROW_SIG * LANES
_SC = _ROW_SCR * LANES
_Y = _ROW_Y * LANES


def _max_typing(typingctx, a, b):
    """Type max(a, b) of two floats as one select (b > a ? b : a: NaN in b gives a), as Python.

    The numba builtin is a call the loop vectoriser does not see through, and an inline
    function costs a pass of numba's IR inlining per use (compile time).
    """
    def codegen(context, builder, signature, args):
        x, y = args
        return builder.select(builder.fcmp_ordered('>', y, x), y, x)
    return types.float64(types.float64, types.float64), codegen


_max: Any = intrinsic(_max_typing)  # Any: mypy counts the typing context


def _min_typing(typingctx, a, b):
    """Type min(a, b) of two floats as one select (b < a ? b : a), as Python."""
    def codegen(context, builder, signature, args):
        x, y = args
        return builder.select(builder.fcmp_ordered('<', y, x), y, x)
    return types.float64(types.float64, types.float64), codegen


_min: Any = intrinsic(_min_typing)  # Any: mypy counts the typing context


def _zero_if_emptying_typing(typingctx, x, d):
    """Type "0 where x < 0 and d < 0, else d" as one select (see :func:`_max`); NaN passes.

    A compartment that is empty cannot lose more (as in simglucose).
    """
    def codegen(context, builder, signature, args):
        xv, dv = args
        zero = context.get_constant(types.float64, 0.0)
        empty = builder.and_(builder.fcmp_ordered('<', xv, zero),
                             builder.fcmp_ordered('<', dv, zero))
        return builder.select(empty, zero, dv)
    return types.float64(types.float64, types.float64), codegen


_zero_if_emptying: Any = intrinsic(_zero_if_emptying_typing)  # Any: mypy counts the typing context


# expm1(y) for |y| <= 38.2: the Taylor polynomial of y / 128, doubled seven times through
# expm1(2z) = expm1(z) (expm1(z) + 2). Arithmetic only, so the lane loops vectorise (this numba
# has no vector libm), and without the cancellation of exp(y) - 1 near 0.
_EXPM1_TAYLOR = tuple(1.0 / math.factorial(i) for i in range(13))


@numba.njit(cache=True, error_model='numpy', inline='always')
def _expm1_small(y):
    z = y * 0.0078125
    c = _EXPM1_TAYLOR
    d = c[12]
    d = c[11] + z * d
    d = c[10] + z * d
    d = c[9] + z * d
    d = c[8] + z * d
    d = c[7] + z * d
    d = c[6] + z * d
    d = c[5] + z * d
    d = c[4] + z * d
    d = c[3] + z * d
    d = c[2] + z * d
    d = c[1] + z * d
    d = z * d
    for _ in range(7):
        d = d * (d + 2.0)
    return d


@numba.njit(cache=True, error_model='numpy', inline='always')
def fast_tanh(x):
    """Return tanh(x) to 1e-14 (absolute and relative); exactly +-1 beyond |x| = 19.1."""
    # On |x| (odd symmetry): expm1 of a large negative argument is -1 + tiny, off by an ulp.
    d = _expm1_small(2.0 * _min(abs(x), 19.1))
    t = d / (d + 2.0)
    return -t if x < 0.0 else t


@numba.njit(cache=True, error_model='numpy', inline='always')
def _gastric_emptying(qsto, meal_mg, B, k):
    """Dalla Man 2007 nonlinear gastric emptying k_empt, 1/min, of lane k (qsto, meal in mg)."""
    # Branch-free so the lane loop vectorises: without a meal (D = 0) k_empt is kmax.
    meal = meal_mg if meal_mg > 0.0 else 1.0
    alpha = 5.0 / (2.0 * meal * (1.0 - B[_PA + P.B * _L + k]))
    beta = 5.0 / (2.0 * meal * B[_PA + P.D * _L + k])
    kmax = B[_PA + P.KMAX * _L + k]
    kmin = B[_PA + P.KMIN * _L + k]
    k_empt = kmin + (kmax - kmin) / 2.0 * (
        fast_tanh(alpha * (qsto - B[_PA + P.B * _L + k] * meal))
        - fast_tanh(beta * (qsto - B[_PA + P.D * _L + k] * meal)) + 2.0)
    return k_empt if meal_mg > 0.0 else kmax


@numba.njit(cache=True, error_model='numpy', inline='always')
def _glucose_fluxes(gp, gt, B, k, egp_extra, ra, uid):
    """Return (dGp/dt, dGt/dt) of lane k's glucose subsystem for utilisation ``uid``, mg/kg/min."""
    hepatic_glucagon = B[_SC + 3 * _L + k]
    egp = _max(B[_PA + P.KP1 * _L + k] - B[_PA + P.KP2 * _L + k] * gp
               - B[_PA + P.KP3 * _L + k] * B[_X + S.ID * _L + k] + hepatic_glucagon + egp_extra,
               0.0)
    ke1 = B[_PA + P.KE1 * _L + k]  # loaded before the test: a load under a branch stays a branch
    ke2 = B[_PA + P.KE2 * _L + k]
    excretion = ke1 * (gp - ke2) if gp > ke2 else 0.0
    k1 = B[_PA + P.K1 * _L + k]
    k2 = B[_PA + P.K2 * _L + k]
    dgp = egp + ra - B[_PA + P.FSNC * _L + k] - excretion - k1 * gp + k2 * gt
    dgt = -uid + k1 * gp - k2 * gt
    return _zero_if_emptying(gp, dgp), _zero_if_emptying(gt, dgt)


@numba.njit(cache=True, error_model='numpy')
def rhs(B, bench, n):
    """Write dx/dt of every state except the exactly-solved exercise signals for a block.

    The block ``B`` (:func:`_block`) holds, for :data:`LANES` patients of one exercise model
    (``bench``) side by side, the state (rows ``_ROW_X``), parameters, inputs and the exercise
    signals h, theta, w at this instant (bench: h, s, w); dx/dt goes to rows ``_ROW_DX``, 0
    for the signals' own slots (the step solves them exactly), for the first ``n`` lanes. One
    flat array with constant row offsets, branch-free lane loops and a lane count known only at
    run time (a loop of constant length is unrolled before the loop vectoriser runs, and stays
    scalar): LLVM vectorises every loop across the patients. Paper model: the published
    utilisation. Bench model (:mod:`virtual_patient.exercise`, items 3-5): contraction-mediated
    uptake on Vm0, the sensitivity state on insulin above zero, and the delayed hepatic
    response, which never takes plasma glucose above the shadow GP0 -- the same subsystem
    integrated without exercise -- so that exercise cannot raise glucose (the shadow is where
    glucose would be).
    """
    for k in range(n):
        bw = B[_PA + P.BW * _L + k]
        # Meal: stomach (solid, liquid), gut, rate of appearance; dextrose bypasses the stomach.
        q1 = B[_X + S.QSTO1 * _L + k]
        q2 = B[_X + S.QSTO2 * _L + k]
        k_empt = _gastric_emptying(q1 + q2, B[_IN + U.MEAL_SIZE * _L + k], B, k)
        B[_DX + S.QSTO1 * _L + k] = -B[_PA + P.KMAX * _L + k] * q1 + B[_IN + U.CHO * _L + k]
        B[_DX + S.QSTO2 * _L + k] = B[_PA + P.KMAX * _L + k] * q1 - k_empt * q2
        B[_DX + S.QGUT * _L + k] = k_empt * q2 - B[_PA + P.KABS * _L + k] * B[_X + S.QGUT * _L + k]
        ra = B[_PA + P.F * _L + k] * B[_PA + P.KABS * _L + k] * B[_X + S.QGUT * _L + k] / bw
        tmax_dex = B[_PA + P.TMAX_DEX * _L + k]
        dex1 = B[_X + S.QDEX1 * _L + k]
        dex2 = B[_X + S.QDEX2 * _L + k]
        B[_DX + S.QDEX1 * _L + k] = _zero_if_emptying(
            dex1, B[_IN + U.DEXTROSE * _L + k] - dex1 / tmax_dex)
        B[_DX + S.QDEX2 * _L + k] = _zero_if_emptying(dex2, (dex1 - dex2) / tmax_dex)
        B[_SC + 0 * _L + k] = ra + B[_PA + P.F * _L + k] * dex2 / tmax_dex / bw

        # Insulin kinetics, action, subcutaneous absorption.
        ip = B[_X + S.IP * _L + k]
        il = B[_X + S.IL * _L + k]
        isc1 = B[_X + S.ISC1 * _L + k]
        isc2 = B[_X + S.ISC2 * _L + k]
        insulin_pmol_per_kg_min = B[_IN + U.INSULIN * _L + k] * PMOL_PER_U / bw
        pm1 = B[_PA + P.M1 * _L + k]
        pm2 = B[_PA + P.M2 * _L + k]
        ka1 = B[_PA + P.KA1 * _L + k]
        ka2 = B[_PA + P.KA2 * _L + k]
        kd = B[_PA + P.KD * _L + k]
        ki = B[_PA + P.KI * _L + k]
        p2u = B[_PA + P.P2U * _L + k]
        ksc = B[_PA + P.KSC * _L + k]
        B[_DX + S.IP * _L + k] = _zero_if_emptying(
            ip, -(pm2 + B[_PA + P.M4 * _L + k]) * ip + pm1 * il + ka1 * isc1 + ka2 * isc2)
        i_plasma = ip / B[_PA + P.VI * _L + k]
        B[_DX + S.X * _L + k] = (-p2u * B[_X + S.X * _L + k]
                                 + p2u * (i_plasma - B[_PA + P.IB * _L + k]))
        B[_DX + S.I1 * _L + k] = -ki * (B[_X + S.I1 * _L + k] - i_plasma)
        B[_DX + S.ID * _L + k] = -ki * (B[_X + S.ID * _L + k] - B[_X + S.I1 * _L + k])
        B[_DX + S.IL * _L + k] = _zero_if_emptying(
            il, -(pm1 + B[_PA + P.M30 * _L + k]) * il + pm2 * ip)
        B[_DX + S.ISC1 * _L + k] = _zero_if_emptying(
            isc1, insulin_pmol_per_kg_min - (ka1 + kd) * isc1)
        B[_DX + S.ISC2 * _L + k] = _zero_if_emptying(isc2, kd * isc1 - ka2 * isc2)
        gs = B[_X + S.GS * _L + k]
        B[_DX + S.GS * _L + k] = _zero_if_emptying(gs, -ksc * gs + ksc * B[_X + S.GP * _L + k])

        (B[_DX + S.HSC1 * _L + k], B[_DX + S.HSC2 * _L + k], B[_DX + S.H_GLU * _L + k],
         B[_DX + S.XH * _L + k]) = _glucagon_rhs(
            B[_X + S.HSC1 * _L + k], B[_X + S.HSC2 * _L + k], B[_X + S.H_GLU * _L + k],
            B[_X + S.XH * _L + k], B[_IN + U.GLUCAGON * _L + k], bw, B[_PA + P.KH1 * _L + k],
            B[_PA + P.KH2 * _L + k], B[_PA + P.KH3 * _L + k], B[_PA + P.N_GLU * _L + k],
            B[_PA + P.VH * _L + k], B[_PA + P.HB * _L + k], B[_PA + P.KXH * _L + k])
        # The glucagon term of EGP, shared by the glucose and the shadow fluxes (the loop that
        # computed it inside them did not vectorise).
        B[_SC + 3 * _L + k] = _glucagon_egp(
            B[_X + S.XH * _L + k], B[_PA + P.ZETA * _L + k],
            B[_PA + P.GLU_EMAX_FRAC * _L + k] * B[_PA + P.EGP_B * _L + k],
            _hepatic_insulin(B[_X + S.ID * _L + k], B[_PA + P.IB * _L + k],
                             B[_PA + P.GLU_INS_NULL * _L + k]))
        B[_DX + S.H * _L + k] = 0.0
        B[_DX + S.THETA * _L + k] = 0.0
        B[_DX + S.W * _L + k] = 0.0
        B[_DX + S.YHR * _L + k] = 0.0

    # Utilisation and production with the selected exercise model.
    if bench:
        for k in range(n):
            gt = B[_X + S.GT * _L + k]
            km0_factor = _max(1.0 - B[_PA + P.EPS * _L + k] * B[_SG + 2 * _L + k],
                              B[_PA + P.KM0_FACTOR_MIN * _L + k])
            # No uptake from an empty tissue compartment: a Runge-Kutta stage may step Gt below
            # 0 when a large exercise uptake meets a nearly empty Gt (a negative uptake would be
            # glucose made by muscle, and the stages would oscillate).
            gt_pos = _max(gt, 0.0)
            vm0 = B[_PA + P.VM0 * _L + k]
            ib = B[_PA + P.IB * _L + k]
            xi = B[_X + S.X * _L + k]
            mm = gt_pos / (B[_PA + P.KM0 * _L + k] * km0_factor + gt_pos)
            mm_rest = gt_pos / (B[_PA + P.KM0 * _L + k] + gt_pos)
            insulin_above_zero = _max(xi + ib, 0.0)
            # Exercise adds uptake whatever the sign of X: Km0 (1 - eps w) acts on the
            # contraction-mediated Vm0 part only, never on a below-basal (negative) Vmx X.
            contraction = (vm0 * (1.0 + B[_PA + P.BETA * _L + k] * B[_SG + 0 * _L + k]) * mm
                           - vm0 * mm_rest)
            sensitivity = B[_SG + 1 * _L + k] * vm0 * insulin_above_zero / ib * mm
            B[_SC + 1 * _L + k] = ((vm0 + B[_PA + P.VMX * _L + k] * xi) * mm_rest + contraction
                                   + sensitivity)
            # The liver matches the sensitivity uptake at up to basal insulin (fasting glucose
            # holds); what insulin above basal adds is not compensated, and f_I blunts the rest.
            at_basal = B[_SG + 1 * _L + k] * vm0 * _min(insulin_above_zero / ib, 1.0) * mm
            rate = 1.0 / B[_PA + P.TAU_EGP * _L + k]
            m1 = B[_X + S.MEX1 * _L + k]
            m2 = B[_X + S.MEX2 * _L + k]
            m3 = B[_X + S.MEX3 * _L + k]
            m4 = B[_X + S.MEX4 * _L + k]
            B[_DX + S.MEX1 * _L + k] = (contraction - m1) * rate
            B[_DX + S.MEX2 * _L + k] = (m1 - m2) * rate
            B[_DX + S.MEX3 * _L + k] = (m2 - m3) * rate
            B[_DX + S.MEX4 * _L + k] = (m3 - m4) * rate
            stages = B[_PA + P.EGP_STAGES * _L + k]
            drive = m3 if stages < 3.5 else m4
            drive = m2 if stages < 2.5 else drive
            drive = m1 if stages < 1.5 else drive
            hepatic = _hepatic_insulin(B[_X + S.ID * _L + k], ib, B[_PA + P.GLU_INS_NULL * _L + k])
            gp0 = B[_X + S.GP0 * _L + k]
            gt0 = B[_X + S.GT0 * _L + k]
            deficit = _max(gp0 - B[_X + S.GP * _L + k], 0.0)
            B[_SC + 2 * _L + k] = _min(
                (B[_PA + P.RHO_EGP * _L + k] * _max(drive, 0.0) + at_basal) * hepatic,
                B[_PA + P.GUARD_RATE * _L + k] * deficit)
            gt0_pos = _max(gt0, 0.0)
            uid0 = ((vm0 + B[_PA + P.VMX * _L + k] * xi) * gt0_pos
                    / (B[_PA + P.KM0 * _L + k] + gt0_pos))
            B[_DX + S.GP0 * _L + k], B[_DX + S.GT0 * _L + k] = _glucose_fluxes(
                gp0, gt0, B, k, 0.0, B[_SC + 0 * _L + k], uid0)
    else:
        for k in range(n):
            gt = B[_X + S.GT * _L + k]
            km0_factor = _max(1.0 - B[_PA + P.EPS * _L + k] * B[_SG + 2 * _L + k],
                              B[_PA + P.KM0_FACTOR_MIN * _L + k])
            mm = gt / (B[_PA + P.KM0 * _L + k] * km0_factor + gt)
            vm = (B[_PA + P.VM0 * _L + k] * (1.0 + B[_PA + P.BETA * _L + k] * B[_SG + 0 * _L + k])
                  + B[_PA + P.VMX * _L + k]
                  * (1.0 + B[_PA + P.GAMMA * _L + k] * B[_SG + 1 * _L + k]) * B[_X + S.X * _L + k])
            B[_SC + 1 * _L + k] = vm * mm
            B[_SC + 2 * _L + k] = 0.0
            B[_DX + S.MEX1 * _L + k] = 0.0
            B[_DX + S.MEX2 * _L + k] = 0.0
            B[_DX + S.MEX3 * _L + k] = 0.0
            B[_DX + S.MEX4 * _L + k] = 0.0
            B[_DX + S.GP0 * _L + k] = 0.0
            B[_DX + S.GT0 * _L + k] = 0.0
    for k in range(n):
        B[_DX + S.GP * _L + k], B[_DX + S.GT * _L + k] = _glucose_fluxes(
            B[_X + S.GP * _L + k], B[_X + S.GT * _L + k], B, k, B[_SC + 2 * _L + k],
            B[_SC + 0 * _L + k], B[_SC + 1 * _L + k])


@numba.njit(cache=True)
def _block(p):
    """Return an empty block (:func:`rhs`) with parameter rows ``p`` (N_PARAMS, LANES) set."""
    B = np.zeros(_BLOCK_ROWS * LANES)
    for i in range(N_PARAMS):
        for k in range(LANES):
            B[_PA + i * _L + k] = p[i, k]
    return B


@numba.njit(cache=True, inline='always')
def _stage_time(m, dt, n_sub, dt_min):
    """Stage time m dt / 2 as the Runge-Kutta sub-steps form it (j dt, j dt + dt/2), or dt_min."""
    if m == 2 * n_sub + 1:
        return dt_min
    j = m // 2
    return j * dt + 0.5 * dt if m % 2 == 1 else j * dt


@numba.njit(cache=True, error_model='numpy')
def decay_tables(B, dt_min, n_sub, n):
    """Return the exercise decay factors of block ``B``'s lanes at the step's stage times.

    Shape (4, 2 n_sub + 2, LANES): exp(-s/tau_h), exp(-s/tau_theta) (the paper's theta at rest:
    exp(-(0 + 1/tau_theta) s)), exp(-kappa s) at s = m dt / 2 (m = 0..2 n_sub, as the
    Runge-Kutta stages form it) and s = dt_min; row 3, column 0: exp(-dt_min/tau_Y). They depend
    on the patient only: the batch computes them once, not 15 exponentials a minute.
    """
    rows = 2 * n_sub + 2
    dec = np.zeros((4, rows, LANES))
    dt = dt_min / n_sub
    for k in range(n):
        bench = B[_PA + P.EX_MODEL * _L + k] > 0.5
        for m in range(rows):
            s = _stage_time(m, dt, n_sub, dt_min)
            dec[0, m, k] = math.exp(-s / B[_PA + P.TAU_H * _L + k])
            dec[1, m, k] = (math.exp(-s / B[_PA + P.TAU_THETA * _L + k]) if bench
                            else math.exp(-(0.0 + 1.0 / B[_PA + P.TAU_THETA * _L + k]) * s))
            dec[2, m, k] = math.exp(-B[_PA + P.KAPPA * _L + k] * s)
        dec[3, 0, k] = math.exp(-dt_min / B[_PA + P.TAU_Y * _L + k])
    return dec


@numba.njit(cache=True, error_model='numpy')
def _stage(B, sig, m, bench, n):
    """Evaluate :func:`rhs` at stage ``m``'s signals; the slope is left in rows _ROW_DX."""
    for c in range(3):
        for k in range(n):
            B[_SG + c * _L + k] = sig[c, m, k]
    rhs(B, bench, n)


@numba.njit(cache=True, error_model='numpy')
def _step(B, n, dt_min, n_sub, dec, sig, saturated):
    """Advance lanes 0..n-1 of block ``B`` (rows _ROW_Y) by ``dt_min`` min, inputs (_ROW_U) held.

    One exercise model for all lanes. ``dec`` is :func:`decay_tables`, ``sig`` scratch of
    shape (5, 2 n_sub + 2, LANES) (rows 0-2 the signals, 3-4 their scratch), so a batch run
    allocates nothing per minute. The exercise signals are evaluated once at each of the
    2 n_sub + 1 distinct Runge-Kutta stage times (a sub-step's end is the next one's start), in
    loops over the lanes. Adds 1.0 to ``saturated[k]`` if lane k's Km0 factor (1 - eps w) was
    saturated during the interval.
    """
    rows = 2 * n_sub + 2
    bench = B[_PA + P.EX_MODEL * _L + 0] > 0.5
    dt = dt_min / n_sub
    # The signals at every stage time, in loops over the lanes (contiguous rows, no branch:
    # they vectorise); the powers and exponentials that depend on u_hr go first, lane by lane,
    # into scratch rows sig[3] (theta's decay factors) and sig[4, 0] (the activated u_hr).
    if bench:
        for k in range(n):
            # The bench model acts on the activated deviation a(Y) u_hr, with the activation
            # of Breton's low-passed deviation Y at the start of the step held over the step.
            u_hr = B[_IN + U.U_HR * _L + k]
            ua = 0.0
            if u_hr != 0.0:
                ua = u_hr * _activation(B[_Y + S.YHR * _L + k], B[_PA + P.HRR * _L + k],
                                        B[_PA + P.R50 * _L + k], B[_PA + P.HILL_N * _L + k])
            sig[4, 0, k] = ua
        for m in range(rows):
            for k in range(n):
                sig[0, m, k], sig[1, m, k], sig[2, m, k] = _bench_exercise_decayed(
                    B[_Y + S.H * _L + k], B[_Y + S.THETA * _L + k], B[_Y + S.W * _L + k],
                    sig[4, 0, k], B[_PA + P.SENS_GAIN * _L + k], B[_PA + P.TAU_THETA * _L + k],
                    dec[0, m, k], dec[1, m, k], dec[2, m, k])
        for k in range(n):
            # w moves monotonically from w0 towards ua over the step.
            w_start = _max(sig[4, 0, k], B[_Y + S.W * _L + k])
            over = 1.0 - B[_PA + P.EPS * _L + k] * w_start < B[_PA + P.KM0_FACTOR_MIN * _L + k]
            saturated[k] += 1.0 if over else 0.0
    else:
        for k in range(n):
            u_hr = B[_IN + U.U_HR * _L + k]
            if u_hr == 0.0:  # at rest theta decays at the tabulated rate
                for m in range(rows):
                    sig[3, m, k] = dec[1, m, k]
            else:
                rate = _theta_rate(u_hr, B[_PA + P.TAU_THETA * _L + k])[1]
                for m in range(rows):
                    sig[3, m, k] = math.exp(-rate * _stage_time(m, dt, n_sub, dt_min))
        for m in range(rows):
            for k in range(n):
                u_hr = B[_IN + U.U_HR * _L + k]
                phi, rate = _theta_rate(u_hr, B[_PA + P.TAU_THETA * _L + k])
                sig[0, m, k], sig[1, m, k], sig[2, m, k] = _exercise_decayed(
                    B[_Y + S.H * _L + k], B[_Y + S.THETA * _L + k], B[_Y + S.W * _L + k], u_hr,
                    B[_IN + U.EXERCISING * _L + k], phi, rate, dec[0, m, k], sig[3, m, k],
                    dec[2, m, k])
        for k in range(n):
            ex = B[_IN + U.EXERCISING * _L + k]
            w_start = B[_IN + U.U_HR * _L + k] if ex > 0.5 else B[_Y + S.W * _L + k]
            over = 1.0 - B[_PA + P.EPS * _L + k] * w_start < B[_PA + P.KM0_FACTOR_MIN * _L + k]
            saturated[k] += 1.0 if over else 0.0
    size = N_STATES * LANES
    x = _ROW_X * LANES
    dx = _ROW_DX * LANES
    y = _ROW_Y * LANES
    k1 = _ROW_K * LANES
    k2 = k1 + size
    k3 = k2 + size
    half = 0.5 * dt
    sixth = dt / 6.0
    # One call site of the right-hand side (stage s of sub-step j reads the signals at stage
    # time 2 j + (s + 1) // 2): each call site inlines a copy of the vectorised loops, and four
    # copies doubled the compile time.
    for i in range(size):
        B[x + i] = B[y + i]
    for j in range(n_sub):
        for s in range(4):
            _stage(B, sig, 2 * j + (s + 1) // 2, bench, n)
            if s == 0:
                for i in range(size):
                    B[k1 + i] = B[dx + i]
                    B[x + i] = B[y + i] + half * B[dx + i]
            elif s == 1:
                for i in range(size):
                    B[k2 + i] = B[dx + i]
                    B[x + i] = B[y + i] + half * B[dx + i]
            elif s == 2:
                for i in range(size):
                    B[k3 + i] = B[dx + i]
                    B[x + i] = B[y + i] + dt * B[dx + i]
            else:
                for i in range(size):
                    B[y + i] += sixth * (B[k1 + i] + 2.0 * B[k2 + i] + 2.0 * B[k3 + i]
                                         + B[dx + i])
                    B[x + i] = B[y + i]
                # The derivative's cut acts only at a stage: a sub-step that starts just above
                # 0 and falls ends below it, by a fraction of dt |dx|, and stays there (a floor
                # of -0.16 mg/dL of plasma glucose at 1 sub-step, -0.04 at 4). Clamping the
                # sub-step's end at 0 removes that floor at every step size.
                for c in _CLAMPED:
                    for k in range(n):
                        v = _max(B[y + c * _L + k], 0.0)
                        B[y + c * _L + k] = v
                        B[x + c * _L + k] = v
    last = rows - 1
    for k in range(n):
        B[_Y + S.H * _L + k] = sig[0, last, k]
        B[_Y + S.THETA * _L + k] = sig[1, last, k]
        B[_Y + S.W * _L + k] = sig[2, last, k]
    if bench:
        for k in range(n):
            u_hr = B[_IN + U.U_HR * _L + k]
            B[_Y + S.YHR * _L + k] = u_hr + (B[_Y + S.YHR * _L + k] - u_hr) * dec[3, 0, k]


@numba.njit(cache=True, error_model='numpy')
def advance(x, p, u, dt_min, n_sub):
    """Return the state ``dt_min`` minutes after ``x`` with inputs ``u`` held constant.

    Also returns 1.0 if the Km0 factor (1 - eps w) was saturated during the interval, else 0.0.
    The node's session and :func:`simulate_batch` both step through :func:`_step`, here with
    one lane of the block in use (the lane loops' scalar remainder: the same arithmetic).
    """
    pl = np.zeros((p.shape[0], LANES))
    pl[:, 0] = p
    B = _block(pl)
    for i in range(N_STATES):
        B[_Y + i * _L] = x[i]
    for i in range(N_INPUTS):
        B[_IN + i * _L] = u[i]
    saturated = np.zeros(LANES)
    _step(B, 1, dt_min, n_sub, decay_tables(B, dt_min, n_sub, 1),
          np.empty((5, 2 * n_sub + 2, LANES)), saturated)
    y = np.empty(N_STATES)
    for i in range(N_STATES):
        y[i] = B[_Y + i * _L]
    return y, saturated[0]


@numba.njit(cache=True, error_model='numpy')
def _blocks(params):
    """Return (order, starts, counts): patients of one exercise model grouped in LANES blocks."""
    n_pat = params.shape[0]
    order = np.empty(n_pat, np.intp)
    n_bench = 0
    for k in range(n_pat):
        if params[k, P.EX_MODEL] > 0.5:
            order[n_bench] = k
            n_bench += 1
    j = n_bench
    for k in range(n_pat):
        if not params[k, P.EX_MODEL] > 0.5:
            order[j] = k
            j += 1
    n_blocks = (n_bench + LANES - 1) // LANES + (n_pat - n_bench + LANES - 1) // LANES
    starts = np.empty(n_blocks, np.intp)
    counts = np.empty(n_blocks, np.intp)
    b = 0
    for lo, hi in ((0, n_bench), (n_bench, n_pat)):
        for s in range(lo, hi, LANES):
            starts[b] = s
            counts[b] = min(LANES, hi - s)
            b += 1
    return order, starts, counts


def simulate_batch(x0, params, inputs, n_sub, record=None, input_rows=None):
    """Integrate many patients over many 1-minute intervals in one compiled call.

    Patients run in blocks of :data:`LANES` of one exercise model (a short block repeats its
    last patient); the blocks are split over ``numba.get_num_threads()`` Python threads (in
    chunks, eight a thread, taken in turn), each running the compiled block loop with the GIL
    released (a ``prange`` kernel took 3x as long to compile, with no faster run).

    Parameters
    ----------
    x0 : ndarray, shape (n, N_STATES)
        Initial states.
    params : ndarray, shape (n, N_PARAMS)
        Parameter rows (:func:`virtual_patient.params.model_parameters`).
    inputs : ndarray, shape (n, M, N_INPUTS), or (r, M, N_INPUTS) with ``input_rows``
        Inputs of minute t = 0..M-1, held over [t, t+1).
    n_sub : int
        RK4 sub-steps per minute.
    record : sequence of int, optional
        The states to return (:class:`S` indices, in this order); default all. A caller that
        reads only glucose saves writing (and first-touching) the rest: 1000 patient-days of
        all states are 334 MB.
    input_rows : ndarray of int, shape (n,), optional
        Patient k's inputs are ``inputs[input_rows[k]]`` (a population that repeats patients
        passes each distinct input set once, not an 80 MB copy); default row k.

    Returns
    -------
    states : ndarray, shape (n, M + 1, len(record))
        Row t is the state at the start of minute t (default: all N_STATES states).
    saturated_minutes : ndarray, shape (n,)
        Minutes in which the Km0 factor was saturated.
    """
    n_pat, n_min = x0.shape[0], inputs.shape[1]
    rec = np.arange(x0.shape[1]) if record is None else np.asarray(record, dtype=np.intp)
    rows = np.arange(n_pat) if input_rows is None else np.asarray(input_rows, dtype=np.intp)
    if rows.shape != (n_pat,) or (n_pat and not 0 <= rows.min() <= rows.max() < len(inputs)):
        raise ValueError(f'input_rows must give one row of inputs ({len(inputs)}) per patient '
                         f'({n_pat})')
    if rec.ndim != 1 or (len(rec) and not 0 <= rec.min() <= rec.max() < x0.shape[1]):
        raise ValueError(f'record must list state indices below {x0.shape[1]}, got {record}')
    # Allocated by numpy, which asks for transparent huge pages: first-touching 334 MB of
    # states (1000 patient-days) through numba's allocator costs 0.3-0.5 s of page faults.
    out = np.empty((n_pat, n_min + 1, len(rec)))
    saturated = np.zeros(n_pat)
    order, starts, counts = _blocks(params)
    n_threads = min(numba.get_num_threads(), len(starts))
    args = (x0, params, inputs, rows, n_sub, out, rec, saturated, order, starts, counts)
    if n_threads <= 1:
        _simulate_blocks(*args, 0, len(starts))
    else:
        # Eight chunks a thread, taken in turn: on a shared machine a thread whose core is
        # busy does fewer of them, instead of the other thread waiting for its half.
        cuts = np.unique(np.linspace(0, len(starts), 8 * n_threads + 1).astype(int))
        with ThreadPoolExecutor(n_threads) as pool:
            list(pool.map(lambda i: _simulate_blocks(*args, cuts[i], cuts[i + 1]),
                          range(len(cuts) - 1)))
    return out, saturated


@numba.njit(cache=True, nogil=True, error_model='numpy')
def _simulate_blocks(x0, params, inputs, rows, n_sub, out, record, saturated, order, starts,
                     counts, first, stop):
    """Fill ``out`` (states ``record``) and ``saturated`` of blocks ``first``..``stop`` - 1."""
    n_min = inputs.shape[1]
    n = x0.shape[1]
    n_in = inputs.shape[2]
    n_rec = record.shape[0]
    for b in range(first, stop):
        lanes = np.empty(LANES, np.intp)
        for lane in range(LANES):
            lanes[lane] = order[starts[b] + min(lane, counts[b] - 1)]
        pl = np.empty((params.shape[1], LANES))
        for lane in range(LANES):
            pl[:, lane] = params[lanes[lane]]
        B = _block(pl)
        for lane in range(LANES):
            for i in range(n):
                B[_Y + i * _L + lane] = x0[lanes[lane], i]
        n_lanes = counts[b]
        dec = decay_tables(B, 1.0, n_sub, n_lanes)
        sig = np.empty((5, 2 * n_sub + 2, LANES))
        sat = np.zeros(LANES)
        for lane in range(counts[b]):
            for i in range(n_rec):
                out[lanes[lane], 0, i] = x0[lanes[lane], record[i]]
        src = np.empty(LANES, np.intp)
        for lane in range(LANES):
            src[lane] = rows[lanes[lane]]
        for t in range(n_min):
            for lane in range(LANES):
                for i in range(n_in):
                    B[_IN + i * _L + lane] = inputs[src[lane], t, i]
            _step(B, n_lanes, 1.0, n_sub, dec, sig, sat)
            for lane in range(n_lanes):
                for i in range(n_rec):
                    out[lanes[lane], t + 1, i] = B[_Y + record[i] * _L + lane]
        for lane in range(counts[b]):
            saturated[lanes[lane]] = sat[lane]


@numba.njit(cache=True)
def _gastric_emptying_rate_v1(qsto, meal_mg, p):
    """Dalla Man 2007 nonlinear gastric emptying k_empt, 1/min, for stomach content qsto mg."""
    if meal_mg <= 0.0:
        return p[P.KMAX]
    alpha = 5.0 / (2.0 * meal_mg * (1.0 - p[P.B]))
    beta = 5.0 / (2.0 * meal_mg * p[P.D])
    return p[P.KMIN] + (p[P.KMAX] - p[P.KMIN]) / 2.0 * (
        math.tanh(alpha * (qsto - p[P.B] * meal_mg))
        - math.tanh(beta * (qsto - p[P.D] * meal_mg)) + 2.0)


@numba.njit(cache=True, inline='always')
def _glucose_fluxes_v1(gp, gt, x, p, egp_extra, ra, uid):
    """Return (dGp/dt, dGt/dt) of the glucose subsystem for utilisation ``uid`` (mg/kg/min)."""
    hepatic_glucagon = _glucagon_egp_v1(
        x[S.XH], p[P.ZETA], p[P.GLU_EMAX_FRAC] * p[P.EGP_B],
        _hepatic_insulin_v1(x[S.ID], p[P.IB], p[P.GLU_INS_NULL]))
    egp = max(p[P.KP1] - p[P.KP2] * gp - p[P.KP3] * x[S.ID] + hepatic_glucagon + egp_extra,
              0.0)
    excretion = p[P.KE1] * (gp - p[P.KE2]) if gp > p[P.KE2] else 0.0
    dgp = egp + ra - p[P.FSNC] - excretion - p[P.K1] * gp + p[P.K2] * gt
    dgt = -uid + p[P.K1] * gp - p[P.K2] * gt
    if gp < 0.0 and dgp < 0.0:
        dgp = 0.0
    if gt < 0.0 and dgt < 0.0:
        dgt = 0.0
    return dgp, dgt


@numba.njit(cache=True)
def _rhs_v1(x, p, u, h, theta, w, dx):
    """Write dx/dt of every state except the exactly-solved exercise signals into ``dx``.

    ``h``, ``theta``, ``w`` are the exercise signals at this instant (bench: h, s, w); their own
    slots get 0 (:func:`advance` solves them exactly). Paper model: the published utilisation.
    Bench model (:mod:`virtual_patient.exercise`, items 3-5): contraction-mediated uptake on
    Vm0, the sensitivity state on insulin above zero, and the delayed hepatic response, which
    never takes plasma glucose above the shadow GP0 -- the same subsystem integrated without
    exercise -- so that exercise cannot raise glucose (the shadow is where glucose would be).
    """
    bw = p[P.BW]
    bench = p[P.EX_MODEL] > 0.5
    # Meal: stomach (solid, liquid), gut, rate of appearance; dextrose bypasses the stomach.
    qsto = x[S.QSTO1] + x[S.QSTO2]
    k_empt = _gastric_emptying_rate_v1(qsto, u[U.MEAL_SIZE], p)
    dx[S.QSTO1] = -p[P.KMAX] * x[S.QSTO1] + u[U.CHO]
    dx[S.QSTO2] = p[P.KMAX] * x[S.QSTO1] - k_empt * x[S.QSTO2]
    dx[S.QGUT] = k_empt * x[S.QSTO2] - p[P.KABS] * x[S.QGUT]
    ra = p[P.F] * p[P.KABS] * x[S.QGUT] / bw
    tmax_dex = p[P.TMAX_DEX]
    dx[S.QDEX1] = u[U.DEXTROSE] - x[S.QDEX1] / tmax_dex
    dx[S.QDEX2] = (x[S.QDEX1] - x[S.QDEX2]) / tmax_dex
    ra += p[P.F] * x[S.QDEX2] / tmax_dex / bw

    # Utilisation and production with the selected exercise model.
    km0_factor = max(1.0 - p[P.EPS] * w, p[P.KM0_FACTOR_MIN])
    gt = x[S.GT]
    mm = gt / (p[P.KM0] * km0_factor + gt)
    egp_extra = 0.0
    if bench:
        # No uptake from an empty tissue compartment: a Runge-Kutta stage may step Gt below 0
        # when a large exercise uptake meets a nearly empty Gt (a negative uptake would be
        # glucose made by muscle, and the stages would oscillate).
        gt_pos = max(gt, 0.0)
        mm = gt_pos / (p[P.KM0] * km0_factor + gt_pos)
        mm_rest = gt_pos / (p[P.KM0] + gt_pos)
        insulin_above_zero = max(x[S.X] + p[P.IB], 0.0)
        # Exercise adds uptake whatever the sign of X: Km0 (1 - eps w) acts on the
        # contraction-mediated Vm0 part only, never on a below-basal (negative) Vmx X.
        contraction = p[P.VM0] * (1.0 + p[P.BETA] * h) * mm - p[P.VM0] * mm_rest
        sensitivity = theta * p[P.VM0] * insulin_above_zero / p[P.IB] * mm
        uid = (p[P.VM0] + p[P.VMX] * x[S.X]) * mm_rest + contraction + sensitivity
        # The liver matches the sensitivity uptake at up to basal insulin (fasting glucose
        # holds); what insulin above basal adds is not compensated, and f_I blunts the rest.
        at_basal = theta * p[P.VM0] * min(insulin_above_zero / p[P.IB], 1.0) * mm
        rate = 1.0 / p[P.TAU_EGP]
        dx[S.MEX1] = (contraction - x[S.MEX1]) * rate
        dx[S.MEX2] = (x[S.MEX1] - x[S.MEX2]) * rate
        dx[S.MEX3] = (x[S.MEX2] - x[S.MEX3]) * rate
        dx[S.MEX4] = (x[S.MEX3] - x[S.MEX4]) * rate
        drive = x[S.MEX3] if p[P.EGP_STAGES] < 3.5 else x[S.MEX4]
        if p[P.EGP_STAGES] < 2.5:
            drive = x[S.MEX2]
        if p[P.EGP_STAGES] < 1.5:
            drive = x[S.MEX1]
        hepatic = _hepatic_insulin_v1(x[S.ID], p[P.IB], p[P.GLU_INS_NULL])
        deficit = max(x[S.GP0] - x[S.GP], 0.0)
        egp_extra = min((p[P.RHO_EGP] * max(drive, 0.0) + at_basal) * hepatic,
                        p[P.GUARD_RATE] * deficit)
        gt0_pos = max(x[S.GT0], 0.0)
        uid0 = (p[P.VM0] + p[P.VMX] * x[S.X]) * gt0_pos / (p[P.KM0] + gt0_pos)
        dx[S.GP0], dx[S.GT0] = _glucose_fluxes_v1(x[S.GP0], x[S.GT0], x, p, 0.0, ra, uid0)
    else:
        vm = (p[P.VM0] * (1.0 + p[P.BETA] * h)
              + p[P.VMX] * (1.0 + p[P.GAMMA] * theta) * x[S.X])
        uid = vm * mm
        for i in _BENCH_ONLY:
            dx[i] = 0.0
    dgp, dgt = _glucose_fluxes_v1(x[S.GP], gt, x, p, egp_extra, ra, uid)
    dx[S.GP] = dgp
    dx[S.GT] = dgt

    # Insulin kinetics, action, subcutaneous absorption.
    insulin_pmol_per_kg_min = u[U.INSULIN] * PMOL_PER_U / bw
    dx[S.IP] = (-(p[P.M2] + p[P.M4]) * x[S.IP] + p[P.M1] * x[S.IL]
                + p[P.KA1] * x[S.ISC1] + p[P.KA2] * x[S.ISC2])
    i_plasma = x[S.IP] / p[P.VI]
    dx[S.X] = -p[P.P2U] * x[S.X] + p[P.P2U] * (i_plasma - p[P.IB])
    dx[S.I1] = -p[P.KI] * (x[S.I1] - i_plasma)
    dx[S.ID] = -p[P.KI] * (x[S.ID] - x[S.I1])
    dx[S.IL] = -(p[P.M1] + p[P.M30]) * x[S.IL] + p[P.M2] * x[S.IP]
    dx[S.ISC1] = insulin_pmol_per_kg_min - (p[P.KA1] + p[P.KD]) * x[S.ISC1]
    dx[S.ISC2] = p[P.KD] * x[S.ISC1] - p[P.KA2] * x[S.ISC2]
    dx[S.GS] = -p[P.KSC] * x[S.GS] + p[P.KSC] * x[S.GP]

    # A compartment that is empty cannot lose more (as in simglucose).
    for i in _NONNEGATIVE:
        if x[i] < 0.0 and dx[i] < 0.0:
            dx[i] = 0.0

    dx[S.HSC1], dx[S.HSC2], dx[S.H_GLU], dx[S.XH] = _glucagon_rhs_v1(
        x[S.HSC1], x[S.HSC2], x[S.H_GLU], x[S.XH], u[U.GLUCAGON], bw, p[P.KH1], p[P.KH2],
        p[P.KH3], p[P.N_GLU], p[P.VH], p[P.HB], p[P.KXH])
    for i in _EXACT:
        dx[i] = 0.0


@numba.njit(cache=True, inline='always')
def _signals_at(s, h0, th0, w0, u_hr, ex, ua, bench, tau_h, tau_th, kappa, gain):
    """Return the exercise signals a time ``s`` (min) after (h0, th0, w0), the input held."""
    if bench:
        return _bench_exercise_decayed(h0, th0, w0, ua, gain, tau_th, math.exp(-s / tau_h),
                                       math.exp(-s / tau_th), math.exp(-kappa * s))
    phi, rate = _theta_rate(u_hr, tau_th)
    return _exercise_decayed(h0, th0, w0, u_hr, ex, phi, rate, math.exp(-s / tau_h),
                             math.exp(-rate * s), math.exp(-kappa * s))


@numba.njit(cache=True)
def advance_v1(x, p, u, dt_min, n_sub):
    """Return the state ``dt_min`` minutes after ``x``, ``u`` held, by the v1 (pre-issue-13) step.

    Kept as the benchmark's baseline and the accuracy tests' reference (RK4 with ``n_sub``
    sub-steps, the exercise signals evaluated three times per sub-step, arrays allocated per
    call); :func:`advance` is the step in use.

    Also returns 1.0 if the Km0 factor (1 - eps w) was saturated during the interval, else 0.0.
    """
    n = x.shape[0]
    y = x.copy()
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    tmp = np.empty(n)
    u_hr = u[U.U_HR]
    ex = u[U.EXERCISING]
    tau_h = p[P.TAU_H]
    tau_th = p[P.TAU_THETA]
    kappa = p[P.KAPPA]
    gain = p[P.SENS_GAIN]
    bench = p[P.EX_MODEL] > 0.5
    # The bench model acts on the activated deviation a(Y) u_hr, with the activation of
    # Breton's low-passed deviation Y at the start of the step held over the step.
    y0 = x[S.YHR]
    ua = u_hr * _activation_v1(y0, p[P.HRR], p[P.R50], p[P.HILL_N]) if bench else 0.0
    h0 = x[S.H]
    th0 = x[S.THETA]
    w0 = x[S.W]
    if bench:
        w_start = max(ua, w0)  # w moves monotonically from w0 towards ua over the step
    else:
        w_start = u_hr if ex > 0.5 else w0
    saturated = 1.0 if 1.0 - p[P.EPS] * w_start < p[P.KM0_FACTOR_MIN] else 0.0
    dt = dt_min / n_sub
    for j in range(n_sub):
        s0 = j * dt
        ha, ta, wa = _signals_at(s0, h0, th0, w0, u_hr, ex, ua, bench, tau_h, tau_th, kappa,
                                 gain)
        hb, tb, wb = _signals_at(s0 + 0.5 * dt, h0, th0, w0, u_hr, ex, ua, bench, tau_h,
                                 tau_th, kappa, gain)
        hc, tc, wc = _signals_at(s0 + dt, h0, th0, w0, u_hr, ex, ua, bench, tau_h, tau_th,
                                 kappa, gain)
        _rhs_v1(y, p, u, ha, ta, wa, k1)
        for i in range(n):
            tmp[i] = y[i] + 0.5 * dt * k1[i]
        _rhs_v1(tmp, p, u, hb, tb, wb, k2)
        for i in range(n):
            tmp[i] = y[i] + 0.5 * dt * k2[i]
        _rhs_v1(tmp, p, u, hb, tb, wb, k3)
        for i in range(n):
            tmp[i] = y[i] + dt * k3[i]
        _rhs_v1(tmp, p, u, hc, tc, wc, k4)
        for i in range(n):
            y[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    y[S.H], y[S.THETA], y[S.W] = _signals_at(dt_min, h0, th0, w0, u_hr, ex, ua, bench, tau_h,
                                             tau_th, kappa, gain)
    if bench:
        y[S.YHR] = u_hr + (y0 - u_hr) * math.exp(-dt_min / p[P.TAU_Y])
    return y, saturated


@numba.njit(cache=True, parallel=True)
def simulate_batch_v1(x0, params, inputs, n_sub):
    """Integrate many patients like :func:`simulate_batch`, through :func:`advance_v1` (baseline).

    Arguments and returns as :func:`simulate_batch` (kept for the benchmark and the accuracy
    tests: the kernel before issue 13).
    """
    n_pat, n_min = inputs.shape[0], inputs.shape[1]
    out = np.empty((n_pat, n_min + 1, x0.shape[1]))
    saturated = np.zeros(n_pat)
    for k in numba.prange(n_pat):
        x = x0[k].copy()
        out[k, 0] = x
        for t in range(n_min):
            x, sat = advance_v1(x, params[k], inputs[k, t], 1.0, n_sub)
            out[k, t + 1] = x
            saturated[k] += sat
    return out, saturated


def parameter_matrix(patients: list[Patient], exercise_model: str = DEFAULT_EXERCISE_MODEL
                     ) -> np.ndarray:
    """Return the stacked parameter rows of ``patients``, shape (n, N_PARAMS).

    ``exercise_model``: ``bench`` (default) or ``paper`` (:mod:`virtual_patient.exercise`).
    """
    return np.stack([model_parameters(p, exercise_model) for p in patients])


def compile_kernels() -> float:
    """Compile (or load from numba's on-disk cache) the batch and session kernels; return s.

    A cold compile takes 25-40 s on these machines, paid by the first process that steps the
    model; ``make setup`` calls this once after installing, so that a node's warm-up, a test
    worker or a first ``t1d-ap simulate`` loads the cache instead of compiling it again.
    """
    import time
    from virtual_patient.params import get_patient, patient_names
    t0 = time.perf_counter()
    p = parameter_matrix([get_patient(patient_names()[0])])
    x0 = initial_state(get_patient(patient_names()[0]))[None, :]
    simulate_batch(x0, p, np.zeros((1, 2, N_INPUTS)), DEFAULT_SUBSTEPS)
    advance(x0[0].copy(), p[0], np.zeros(N_INPUTS), 1.0, DEFAULT_SUBSTEPS)
    return time.perf_counter() - t0


if __name__ == '__main__':
    print(f'virtual_patient.model: kernels ready in {compile_kernels():.1f} s')
