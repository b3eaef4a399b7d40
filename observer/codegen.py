"""C99 code generation of the observer's step (``hybridcert codegen``): ``hybridcert_observer.h`` and ``.c``.

The generated ``hybridcert_observer_step`` is :meth:`observer.runtime.HybridStateObserver.step` transcribed, from
the same :class:`~hybridcert.observer.packed.PackedObserver` the numpy runtime runs (and nothing else): the
stacked generator recursion over ``vg = [z_contact, z_traverse, u, y~, 1]`` with the packed matrix ``Mg``, the
residual norms, the automaton (``_decide`` with the traverse's impact evidence over the last three samples and
its flank timeout, the guard ``_guard`` with its filtered T_hs^, noise-following margin, relative-speed integral,
the relative speed at the opening and the samples since, back-dated theta_b^ with the half-shaft's relaxation
offset, ``_switch`` and ``_guard_reset``), the estimator update ``_finish`` over ``ve = [x~, u, y~, 1]`` with the
entry gain schedule (the packed ``G_entry[age]`` for the first samples after each identified switch and the start,
then the steady ``G``), the history ring ``_hist`` it writes before each update (``ve``: the estimate before the
update and the sample's inputs; ``impact_backdate_samples + 1`` rows, sized at generation time) and the theta_b^
integration of the measured relative speed plus the decaying relaxation, the back-dated entry into contact (an
entry confirmed by the impact evidence sets ``_backdate``; ``_switch`` then re-runs the contact estimator over the
last ``min(backdate, age)`` stored samples from the stored estimate, ``_rerun_from``), and ``_start`` (the first
sample initialises x and z, and the mode from the sign of T_m unless an initial mode is given).

The known mean of the load rate (``runtime.load_rate_offset_N_m_per_s``, d0) is the last column of every packed
matrix (``Mg``, ``Me``, ``Me_entry``, ``Me_loaded``: F d0, the generators' F and the estimators' W F), which
multiplies the constant 1 at the end of ``vg``, ``ve`` and the history rows (set in ``hybridcert_observer_init``;
a zero column when d0 is 0). The impact's reset map: an entry into contact confirmed by the impact
evidence (``backdate >= 0``) sets T_hs^ to ``IMPACT_C (x~[1] S_x[1] / i - x~[2] S_x[2])``, ``IMPACT_C = c /
S_T_hs`` (0 with ``impact_shaft_torque`` off: T_hs^ = 0 as before), on the current estimate in ``_switch`` and on
the re-run's stored start in ``_rerun_from`` (``impact_torque``). The steady gain's tyre-load schedule (``G_loaded``
in every mode and ``runtime.load_schedule_N_m = [lo, hi]``): when the update uses the steady matrix, ``lam =
(|x~[i_load]| S_load - lo) / (hi - lo)`` on the estimate before the update selects ``_Me_loaded`` from ``lam >= 1``
on and ``M + lam (M_loaded - M)``, formed element by element as numpy does, for ``0 < lam < 1``; the entry schedule
and the re-run's steady samples are not scheduled (as the runtime). ``HYBRIDCERT_LOAD_SCHEDULE`` (in the header) is
1 then, and 0 for gain files without ``G_loaded``, whose generated code has neither ``ME_LOADED`` nor the schedule
(``#if``).

The motor inertia identified in the traverse (the gain file's ``motor_inertia``, ``packed.inertia``) is emitted only for
such a file (``HYBRIDCERT_MOTOR_INERTIA`` 1 in the header; the estimator update and the back-dated re-run are one block
each, its inertia lines kept or dropped, :func:`_variant`): ``inertia_sample`` on every traverse sample before the
update (the trapezoidal integral of the measured ``T_m - b_m omega_m``, a delay line of ``trim_end + 1`` samples, the
six running sums), ``inertia_fit`` in ``switch_to`` out of the traverse, before the back-dated re-run (least squares for
``1 / J_m``, the residual gate, the information-weighted combination with the earlier estimate, the clip), and
``inertia_models``, which forms the estimator matrices of the estimate in the state (``me_now``, ``me_entry_now``,
``me_loaded_now``: the packed ones plus ``s`` times ``DME_LOW`` or ``DME_HIGH``, element by element as numpy) at a fit
only, not per sample. The estimator of the file's own model runs beside it (``ven`` and its history ``hist_n``: the same
gain schedule and ``lam``, the same resets, its own re-run from the packed matrices); the band output is that
estimator's band (``band_and_std`` on its T_hs^) plus ``|T_hs^ - T_hs^_nominal|``, and the estimate's ``J_m_hat_kg_m2``
is ``1 / jm_theta``. The samples in the sums (``jm_n``, the fit's n) are a ``long``, not saturated.

The constant matrices and options are ``static const`` arrays and scalars (the entry schedule is padded to the
longest mode's, with its length per mode); all state is in the caller's ``hybridcert_observer_state`` (no dynamic
memory, no non-const globals). The operations keep the runtime's order, so the double build equals the numpy
observer to rounding (numpy's matrix-vector products may sum in another order; ``relax_a ** since_open`` is C's
``pow``, as CPython's float power is). The unbounded Python counters are saturated in C where the saturation cannot
change a result: ``gcount`` at 3 N, ``age`` at the longest entry schedule or ``impact_backdate_samples`` if that is
more (``min(backdate, age)`` and ``age >= ENTRY_LEN[mode]`` stay exact), ``since_open`` at 2^30 samples.

Why Python string templates (:class:`string.Template`, ``$name`` placeholders that do not clash with C's braces)
and not CasADi's code generator: the step is mostly logic — the automaton, the pending/confirmation counter, the
guard's ring buffers and clipping, the reset map — which a CasADi expression graph can only express with
``if_else`` nodes that evaluate both branches and has no mutable ring buffers or integer state; the linear algebra
is three small constant matrix-vector products, which a loop over a ``static const`` array does as well. A
template keeps the C readable line by line against runtime.py, adds no dependency (this module is numpy only, like
the rest of ``observer/``), and lets ``--real float`` change one typedef.
"""

from __future__ import annotations

import math
from dataclasses import asdict
from pathlib import Path
from string import Template
from typing import Any

import numpy as np

from hybridcert.observer.gainfile import MODE_LABELS
from hybridcert.observer.packed import PackedObserver

HEADER_FILE = "hybridcert_observer.h"
SOURCE_FILE = "hybridcert_observer.c"
REAL_TYPES = ("double", "float")


def _num(value: float) -> str:
    """A C literal that reads back as exactly this double (shortest round-trip repr)."""
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"non-finite constant {value!r} cannot be generated")
    text = repr(value)
    return text if any(c in text for c in ".eE") else text + ".0"


def _matrix(name: str, M: np.ndarray, indent: str = "    ") -> str:
    rows = [indent + "{" + ", ".join(_num(v) for v in row) + "}" for row in np.atleast_2d(M)]
    return f"static const hc_real {name}[{M.shape[0]}][{M.shape[1]}] = {{\n" + ",\n".join(rows) + "\n};"


_HEADER = Template("""\
/* hybridcert_observer.h - generated by `hybridcert codegen` from $source. Do not edit.
 * The hybrid-state observer's step (observer/runtime.py HybridStateObserver.step) in C99, real type $real.
 * Modes: 0 negative_contact, 1 traverse, 2 positive_contact. */
#ifndef HYBRIDCERT_OBSERVER_H
#define HYBRIDCERT_OBSERVER_H

typedef $real hybridcert_real;

#define HYBRIDCERT_NG $ng /* stacked generator states (contact, traverse) */
#define HYBRIDCERT_NX $nx /* continuous-state estimate */
#define HYBRIDCERT_GUARD_N $gN /* guard filter length (samples) */
#define HYBRIDCERT_ENTRY_MAX $entry_max /* the longest entry gain schedule (samples) */
#define HYBRIDCERT_HIST_N $hist_n /* impact_backdate_samples + 1: stored samples for back-dating an impact */
#define HYBRIDCERT_LOAD_SCHEDULE $load_schedule /* 1: the steady gain is scheduled on |T_load^| (G_loaded) */
${inertia_defines}
enum {
    HYBRIDCERT_MODE_AUTO = -1, /* initial mode from the sign of the first T_m */
    HYBRIDCERT_NEGATIVE_CONTACT = 0,
    HYBRIDCERT_TRAVERSE = 1,
    HYBRIDCERT_POSITIVE_CONTACT = 2
};

typedef struct {
    int started;
    int mode;
    hybridcert_real vg[HYBRIDCERT_NG + 6]; /* [z_contact, z_traverse, u, y~, 1] */
    hybridcert_real ve[HYBRIDCERT_NX + 6]; /* [x~, u, y~, 1] */
    hybridcert_real theta_b;
    int pending; /* -1: none */
    int pending_count;
    hybridcert_real gabs;
    hybridcert_real gbuf[HYBRIDCERT_GUARD_N];
    hybridcert_real grate[HYBRIDCERT_GUARD_N];
    hybridcert_real gfbuf[2 * HYBRIDCERT_GUARD_N + 1];
    int gfidx;
    int gidx;
    hybridcert_real gsum;
    hybridcert_real glag;
    int gcount; /* saturates at 3 N (only count < N and count >= 3 N are read) */
    hybridcert_real theta_acc;
    hybridcert_real open_rate_dt; /* the relative speed x T_s when the filtered T_hs^ last had the flank's sign */
    int since_open; /* samples since then (saturates at 2^30) */
    int age; /* samples since the last identified switch or the start (saturates at AGE_MAX: the longest entry
              * schedule, at least impact_backdate_samples) */
    hybridcert_real relax; /* what remains of the half-shaft's relaxation in the traverse */
    hybridcert_real ev1; /* the last two r_t - r_c in the traverse */
    hybridcert_real ev2;
    int flank_count; /* samples at a flank in the traverse */
    int backdate; /* samples to back-date the coming switch into contact by (set by the impact evidence; -1: none) */
    hybridcert_real hist[HYBRIDCERT_HIST_N][HYBRIDCERT_NX + 6]; /* ring of ve before each sample's update */
    int hi; /* the next hist row to write (the oldest) */
    hybridcert_real lam; /* the tyre-load blend of the last steady update (the std's blend) */
    int loss_possible; /* the plant may have lost contact since a sample of this stay, not yet identified */
${inertia_state}} hybridcert_observer_state;

typedef struct {
    int mode;
    hybridcert_real T_hs_N_m;
    hybridcert_real theta_b_rad;
    hybridcert_real residual_contact;
    hybridcert_real residual_traverse;
    hybridcert_real T_hs_band_N_m; /* the certified bound on |T_hs - T_hs^|, over the parameter box when the gain file
                                    * has one (INFINITY: the gain file has no band) */
    hybridcert_real T_hs_std_N_m; /* the filter's standard deviation of the T_hs error (NAN: none) */
${inertia_estimate}    hybridcert_real x_hat[HYBRIDCERT_NX]; /* physical: $state_names */
} hybridcert_observer_estimate;

/* Start again; initial_mode is HYBRIDCERT_MODE_AUTO or a mode (applied at the first sample). */
void hybridcert_observer_init(hybridcert_observer_state *s, int initial_mode);

/* One sample: residuals, mode decision, continuous-state update; the estimate at this sample. */
void hybridcert_observer_step(hybridcert_observer_state *s, hybridcert_real T_m_ref_N_m, hybridcert_real T_m_N_m,
                              hybridcert_real omega_m_rad_s, hybridcert_real omega_w_rad_s, hybridcert_real p_FW_Pa,
                              hybridcert_observer_estimate *out);

const char *hybridcert_mode_name(int mode);

#endif
""")

_SOURCE = Template("""\
/* hybridcert_observer.c - generated by `hybridcert codegen` from $source. Do not edit.
 * Options: $options */
#include <math.h>
#include "hybridcert_observer.h"

typedef hybridcert_real hc_real;
#define HC_SQRT $sqrt
#define HC_POW $pow
#define NG HYBRIDCERT_NG
#define NX HYBRIDCERT_NX
#define NVG (NG + 6) /* vg = [z, u, y~, 1] */
#define NVE (NX + 6) /* ve = [x~, u, y~, 1] */
#define GN HYBRIDCERT_GUARD_N
#define NC $nc
#define NE HYBRIDCERT_ENTRY_MAX
#define NE_DIM $ne_dim /* NE, at least 1 (C has no empty arrays) */
#define HIST_N HYBRIDCERT_HIST_N
#define NEG 0
#define TRAV 1
#define POS 2

$Mg

$Cg

$Me

$Me_entry

$Me_loaded
$Wc

$Wt

static const hc_real SY_INV[3] = {$sy};
static const hc_real SX[NX] = {$sx};
static const hc_real SIGMA_C = $sigma_c;
static const hc_real SIGMA_T = $sigma_t;
static const hc_real ALPHA = $alpha;
static const hc_real ALPHA_FLANK = $alpha_flank; /* alpha (1 - 1e-9) */
static const hc_real KB = $kb;
static const hc_real TS = $Ts;
static const hc_real SX1_OVER_I = $sx1_over_i;
static const hc_real SX2 = $sx2;
static const hc_real S_HS = $S_hs;
static const hc_real IMPACT_C = $impact_c; /* c / S_x[I_HS]: scaled T_hs^ per rad/s at an impact (0: off) */
static const hc_real G_A1 = $a1; /* S_x[1] / i * Ts */
static const hc_real G_A2 = $a2; /* S_x[2] * Ts */
static const hc_real G_MIN = $gmin;
static const hc_real G_MAX = $gmax;
static const hc_real G_FACTOR = $gfactor; /* noise factor * sqrt(pi / 2) */
static const hc_real G_THETA = $gtheta;
static const hc_real G_VAR_A = $gvar_a;
static const hc_real INV_SQRT6 = $inv_sqrt6;
static const int I_HS = $i_hs;
static const int G_LAG_N = $glag_n;
static const int CONFIRM = $confirm;
static const int RETRO = $retro;
static const hc_real RELAX_N = $relax_n; /* c / k of the half-shaft / Ts */
static const hc_real RELAX_A = $relax_a; /* exp(-1 / RELAX_N), 0 if RELAX_N == 0 */
static const hc_real IMPACT_EV = $impact_ev;
static const hc_real ALPHA_IMPACT = $alpha_impact; /* alpha - impact_window_rad */
static const int IMPACT_TIMEOUT = $impact_timeout;
static const int IMPACT_BACKDATE = $impact_backdate; /* samples the impact precedes its confirmation by evidence */
static const int ENTRY_LEN[3] = {$entry_len}; /* the entry schedule's length per mode */
static const int AGE_MAX = $age_max; /* max(NE, IMPACT_BACKDATE, BAND_N): age saturates here; min(backdate, age)
                                      * and the band's age stay exact */
static const int SINCE_OPEN_MAX = 1 << 30; /* RELAX_A ** 2^30 is 0 unless c / k > 1.4e6 Ts */
#define HAS_BAND $has_band /* 1: the gain file has the T_hs error band */
#define BAND_N $band_n /* the longest band table (padded with each table's last entry) */
static const int BAND_LEN[3] = {$band_len};
static const hc_real BAND[3][BAND_N] = {$band};
static const hc_real STD[3][BAND_N] = {$std};
static const hc_real STD_LOADED[3] = {$std_loaded};
static const int STEADY_AGE[3] = {$steady_age};
static const hc_real BAND_TRAVERSE_WINDOW = $band_window; /* the traverse's band once the plant may hit a flank */
static const int HOLD = $hold; /* no switch at an age below this: the band's D - Delta (0: no band) */
static const hc_real BAND_LOSS_STEP = $band_loss_step; /* the most |T_hs| is at the last sample in contact */
static const hc_real BAND_LOSS_MARGIN = $band_loss_margin; /* side T_hs^ above the band the gap allows, unidentified */
${inertia_constants}
const char *hybridcert_mode_name(int mode)
{
    static const char *const names[3] = {$mode_names};
    return (mode >= 0 && mode < 3) ? names[mode] : "unknown";
}

${inertia_functions}static void guard_reset(hybridcert_observer_state *s)
{
    int k;
    for (k = 0; k < GN; ++k) {
        s->gbuf[k] = 0;
        s->grate[k] = 0;
    }
    for (k = 0; k < 2 * GN + 1; ++k) s->gfbuf[k] = 0;
    s->gfidx = 0;
    s->gidx = 0;
    s->gsum = 0;
    s->glag = 0;
    s->gcount = 0;
    s->theta_acc = 0;
    s->open_rate_dt = 0;
    s->since_open = 0;
}

void hybridcert_observer_init(hybridcert_observer_state *s, int initial_mode)
{
    int k, r;
    s->started = 0;
    s->mode = initial_mode;
    for (k = 0; k < NVG; ++k) s->vg[k] = 0;
    for (k = 0; k < NVE; ++k) s->ve[k] = 0;
    s->vg[NVG - 1] = s->ve[NVE - 1] = 1; /* the constant 1 the offset column F d0 multiplies */
    s->theta_b = 0;
    s->age = 0; /* the entry gain schedule's clock */
    s->lam = 0;
    s->loss_possible = 0;
    s->relax = 0;
    s->ev1 = s->ev2 = 0;
    s->flank_count = 0;
    s->backdate = -1; /* no impact evidence */
    for (r = 0; r < HIST_N; ++r)
        for (k = 0; k < NVE; ++k) s->hist[r][k] = 0;
    s->hi = 0;
    s->pending = -1;
    s->pending_count = 0;
    s->gabs = 0;
    guard_reset(s);
${inertia_init}}

static void start(hybridcert_observer_state *s, hc_real T_m, hc_real omega_m, hc_real omega_w)
{
    hc_real x0[NX];
    int r, c;
    for (r = 0; r < NX; ++r) x0[r] = 0;
    x0[$i_y0] = T_m * SY_INV[0];
    x0[$i_y1] = omega_m * SY_INV[1];
    x0[$i_y2] = omega_w * SY_INV[2];
    for (r = 0; r < NX; ++r) s->ve[r] = x0[r];
${inertia_start}    for (c = 0; c < NC; ++c) {
        hc_real acc = 0;
        for (r = 0; r < NX; ++r) acc += WC[r][c] * x0[r];
        s->vg[c] = acc;
    }
    for (c = 0; c < NG - NC; ++c) {
        hc_real acc = 0;
        for (r = 0; r < NX; ++r) acc += WT[r][c] * x0[r];
        s->vg[NC + c] = acc;
    }
    if (s->mode < 0 || s->mode > 2) s->mode = (T_m >= 0) ? POS : NEG;
    s->theta_b = (hc_real)(s->mode - 1) * ALPHA;
    s->started = 1;
}

static int guard(hybridcert_observer_state *s, int side)
{
    const hc_real T = s->ve[I_HS] * S_HS;
    const hc_real rate_dt = s->ve[$i_wm] * G_A1 - s->ve[$i_ww] * G_A2; /* the estimated relative speed x Ts */
    const int i = s->gidx;
    int j, count;
    hc_real T_f, margin, sT, acc;
    s->gsum += T - s->gbuf[i];
    s->gbuf[i] = T;
    j = i - G_LAG_N; /* running sum of the last N/2 rates (the filter's lag), for back-dating */
    s->glag += rate_dt - s->grate[j >= 0 ? j : j + GN];
    s->grate[i] = rate_dt;
    s->gidx = (i + 1 < GN) ? i + 1 : 0;
    if (s->gcount < 3 * GN) s->gcount += 1;
    count = s->gcount;
    if (count < GN) {
        s->theta_acc = 0;
        return 0;
    }
    T_f = s->gsum / (hc_real)GN;
    j = s->gfidx;
    if (count >= 3 * GN) {
        const int n3 = 2 * GN + 1;
        const int a = j - GN, b = j - 2 * GN;
        hc_real d2 = T_f - (hc_real)2.0 * s->gfbuf[a >= 0 ? a : a + n3] + s->gfbuf[b >= 0 ? b : b + n3];
        const hc_real gabs = s->gabs;
        const hc_real cap = (hc_real)3.0 * gabs + G_MIN;
        d2 = (d2 >= 0 ? d2 : -d2) * INV_SQRT6;
        s->gabs = gabs + G_VAR_A * ((d2 < cap ? d2 : cap) - gabs);
    }
    s->gfbuf[j] = T_f;
    s->gfidx = (j < 2 * GN) ? j + 1 : 0;
    margin = G_FACTOR * s->gabs;
    margin = margin > G_MAX ? G_MAX : (margin < G_MIN ? G_MIN : margin);
    sT = side > 0 ? T_f : -T_f;
    if (sT >= 0) {
        s->theta_acc = s->glag;
        s->open_rate_dt = G_LAG_N > 0 ? s->glag / (hc_real)G_LAG_N : rate_dt;
        s->since_open = G_LAG_N;
        return 0;
    }
    if (s->since_open < SINCE_OPEN_MAX) s->since_open += 1;
    acc = s->theta_acc = s->theta_acc + rate_dt;
    if (sT < -margin) return 1;
    return G_THETA > 0 && (side > 0 ? acc : -acc) < -G_THETA;
}

/* Scaled T_hs^ at an impact: c times the estimated relative speed of v = [x~, ...] (twist 0). */
static hc_real impact_torque(const hc_real *v)
{
    return IMPACT_C * (v[$i_wm] * SX1_OVER_I - v[$i_ww] * SX2);
}

/* Contact confirmed by the impact evidence: the impact was `back` samples ago, so run the new mode's estimator
 * (its entry schedule from age 0, then the steady gain, not load-scheduled, as runtime.py) over those samples
 * again from the stored estimate, with the impact's shaft torque as T_hs^ (0 if impact_shaft_torque is off). */
${rerun_from}
static void switch_to(hybridcert_observer_state *s, int target)
{
    int back;
    if (target == TRAV) {
        const int side = s->mode - 1;
        hc_real theta = (hc_real)side * ALPHA;
        s->relax = 0;
        if (RETRO) {
            /* theta_b = theta_d - (theta_d - theta_b): the twist at the opening, -tau omega_rel (tau = c / k),
             * relaxes with tau in the gap (Eq. 6); the integral theta_acc follows theta_d */
            const hc_real offset = -RELAX_N * s->open_rate_dt;
            const hc_real decayed = HC_POW(RELAX_A, (hc_real)s->since_open);
            theta += s->theta_acc + offset * ((hc_real)1.0 - decayed);
            s->relax = offset * decayed;
        }
        s->theta_b = theta < -ALPHA ? -ALPHA : (theta > ALPHA ? ALPHA : theta);
        s->ve[I_HS] = 0; /* reset map: no torque in the gap */
${inertia_gap}        s->ev1 = s->ev2 = 0;
        s->flank_count = 0;
    } else {
        s->theta_b = (hc_real)(target - 1) * ALPHA;
        guard_reset(s);
        if (s->backdate >= 0) s->ve[I_HS] = impact_torque(s->ve); /* the impact showed: reset map to its torque */
${inertia_impact}    }
${inertia_switch}    back = (target != TRAV && s->backdate > 0) ? (s->backdate < s->age ? s->backdate : s->age) : 0;
    s->backdate = -1;
    s->mode = target;
    s->age = 0;
    s->loss_possible = 0;
    s->pending = -1;
    s->pending_count = 0;
    if (back > 0) rerun_from(s, back);
}

/* The certified T_hs error band and the filter's T_hs standard deviation at this sample (runtime.py _band): the
 * tables at the age since the identified switch; in contact at least |T_hs^| from a sample at which the plant may
 * be in the gap, while side T_hs^ is within what the plant in the gap allows; in the traverse at least the window's
 * bound (the plant may be at a flank). */
static void band_and_std(hybridcert_observer_state *s, hc_real T_hs_hat, hc_real *band_out, hc_real *std_out)
{
#if HAS_BAND
    const int mode = s->mode, age = s->age;
    const int k = age < BAND_LEN[mode] ? age : BAND_LEN[mode] - 1;
    hc_real band = BAND[mode][k], std = STD[mode][k];
    if (mode == TRAV) {
        if (band < BAND_TRAVERSE_WINDOW) band = BAND_TRAVERSE_WINDOW; /* a flank from the first sample */
    } else {
        const hc_real side_T = mode == POS ? T_hs_hat : -T_hs_hat;
        if (age >= STEADY_AGE[mode] && s->lam > 0) std += s->lam * (STD_LOADED[mode] - STD[mode][BAND_LEN[mode] - 1]);
        if (side_T <= band + BAND_LOSS_STEP) s->loss_possible = 1; /* from the first sample */
        else if (side_T > band + BAND_LOSS_MARGIN) s->loss_possible = 0;
        if (s->loss_possible) {
            const hc_real a = T_hs_hat >= 0 ? T_hs_hat : -T_hs_hat;
            if (a > band) band = a;
        }
    }
    *band_out = band;
    *std_out = std;
#else
    (void)s;
    (void)T_hs_hat;
    *band_out = (hc_real)INFINITY;
    *std_out = (hc_real)NAN;
#endif
}

static void decide(hybridcert_observer_state *s, hc_real r_c, hc_real r_t)
{
    const int phi_c = r_c <= SIGMA_C;
    const int phi_t = r_t <= SIGMA_T;
    int target = -1, at_flank = 0;
    if (s->mode == TRAV) {
        /* the impact: the contact generator explains the last three samples better than the traverse one */
        const hc_real d = r_t - r_c;
        const hc_real evidence = d + s->ev1 + s->ev2;
        const int side_hat = s->theta_b >= 0 ? POS : NEG;
        s->ev2 = s->ev1;
        s->ev1 = d;
        if (fabs((double)s->theta_b) >= (double)ALPHA_FLANK) {
            s->flank_count += 1;
            if (evidence > IMPACT_EV) {
                target = side_hat;
                at_flank = 1;
                s->backdate = IMPACT_BACKDATE;
            } else if (s->flank_count >= IMPACT_TIMEOUT) {
                target = side_hat;
                at_flank = 1;
            }
        } else {
            s->flank_count = 0; /* the timeout counts consecutive samples at the flank */
            if (fabs((double)s->theta_b) >= (double)ALPHA_IMPACT && evidence > IMPACT_EV) {
                target = side_hat;
                at_flank = 1;
                s->backdate = IMPACT_BACKDATE;
            } else if (phi_c && !phi_t) {
                target = side_hat;
            }
        }
    } else {
        const int g = guard(s, s->mode - 1);
        if (g || (phi_t && !phi_c)) target = TRAV;
    }
    if (target >= 0 && s->age < HOLD) { /* no switch within D - Delta of the last identified one */
        target = -1;
        s->backdate = -1;
    }
    if (target < 0) {
        s->pending = -1;
        s->pending_count = 0;
        return;
    }
    if (at_flank) {
        switch_to(s, target); /* the integrated position reached a flank: no confirmation needed */
        return;
    }
    if (target != s->pending) {
        s->pending = target;
        s->pending_count = 0;
    }
    s->pending_count += 1;
    if (s->pending_count >= CONFIRM) switch_to(s, target);
}

void hybridcert_observer_step(hybridcert_observer_state *s, hc_real T_m_ref_N_m, hc_real T_m_N_m,
                              hc_real omega_m_rad_s, hc_real omega_w_rad_s, hc_real p_FW_Pa,
                              hybridcert_observer_estimate *out)
{
    hc_real tmp[NG > NX ? NG : NX];
    hc_real y0, y1, y2, d[6], r_c, r_t;
    int r, c;
    if (!s->started) start(s, T_m_N_m, omega_m_rad_s, omega_w_rad_s);
    /* 1. the generator bank: residuals, then z+ = Mg [z; u; y~] */
    y0 = T_m_N_m * SY_INV[0];
    y1 = omega_m_rad_s * SY_INV[1];
    y2 = omega_w_rad_s * SY_INV[2];
    s->vg[NG] = s->ve[NX] = T_m_ref_N_m;
    s->vg[NG + 1] = s->ve[NX + 1] = KB * p_FW_Pa;
    s->vg[NG + 2] = s->ve[NX + 2] = y0;
    s->vg[NG + 3] = s->ve[NX + 3] = y1;
    s->vg[NG + 4] = s->ve[NX + 4] = y2;
    for (r = 0; r < 6; ++r) {
        hc_real acc = 0;
        for (c = 0; c < NG; ++c) acc += CG[r][c] * s->vg[c];
        d[r] = acc;
    }
    d[0] -= y0;
    d[1] -= y1;
    d[2] -= y2;
    d[3] -= y0;
    d[4] -= y1;
    d[5] -= y2;
    r_c = HC_SQRT(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
    r_t = HC_SQRT(d[3] * d[3] + d[4] * d[4] + d[5] * d[5]);
    for (r = 0; r < NG; ++r) {
        hc_real acc = 0;
        for (c = 0; c < NVG; ++c) acc += MG[r][c] * s->vg[c];
        tmp[r] = acc;
    }
    for (r = 0; r < NG; ++r) s->vg[r] = tmp[r];
    /* 2. the automaton */
    decide(s, r_c, r_t);
    /* the estimate at this sample */
    out->mode = s->mode;
    for (r = 0; r < NX; ++r) out->x_hat[r] = s->ve[r] * SX[r];
    out->T_hs_N_m = s->mode == TRAV ? (hc_real)0.0 : out->x_hat[I_HS];
    out->theta_b_rad = s->theta_b;
    out->residual_contact = r_c;
    out->residual_traverse = r_t;
${band_out}
    /* 3. the continuous-state update over the coming sample (the entry gain schedule's, then the steady gain,
     * scheduled on |T_load^| if the gain file has G_loaded), then theta_b integration */
${update}    for (r = 0; r < NX; ++r) s->ve[r] = tmp[r];
    if (s->mode == TRAV) {
        /* the measured relative speed (unbiased; the estimator's speeds follow its model), plus what remains
         * of the shaft's relaxation after the lash opened */
        const hc_real rate = s->ve[NX + 3] * SX1_OVER_I - s->ve[NX + 4] * SX2;
        const hc_real relax = s->relax;
        hc_real theta;
        s->relax = relax * RELAX_A;
        theta = s->theta_b + rate * TS + relax * ((hc_real)1.0 - RELAX_A);
        s->theta_b = theta < -ALPHA ? -ALPHA : (theta > ALPHA ? ALPHA : theta);
    }
}
""")

# The estimator's back-dated re-run and its update, for a gain file with or without ``motor_inertia``: each line of
# these blocks starts with a tag and "|" (:func:`_variant`): " " in both, "+" only with the identified motor inertia
# (the estimators of J_m^, the nominal-model estimator ``ven`` beside them, the fit's sample), "-" only without it.

_RERUN_FROM = """\
 |static void rerun_from(hybridcert_observer_state *s, int back)
 |{
 |    hc_real v[NVE], tmp[NX];
+|    int run, j, a, r, c;
+|    /* run 0: the estimator of J_m^ (its matrices now); run 1: the nominal model's, from its own stored x~ */
+|    for (run = 0; run < 2; ++run) {
+|        hc_real *target = run ? s->ven : s->ve;
-|    int j, a, r, c;
-|    {
-|        hc_real *target = s->ve;
 |        j = s->hi - back;
 |        j = j < 0 ? j + HIST_N : j;
 |        for (c = 0; c < NVE; ++c) v[c] = s->hist[j][c];
+|        if (run)
+|            for (c = 0; c < NX; ++c) v[c] = s->hist_n[j][c];
 |        v[I_HS] = impact_torque(v);
 |        for (a = 0; a < back; ++a) {
 |            const int steady = a >= ENTRY_LEN[s->mode];
+|            const hc_real (*me)[NVE] = run ? (steady ? ME[s->mode] : ME_ENTRY[s->mode][a])
+|                                           : (const hc_real (*)[NVE])(steady ? s->me_now[s->mode]
+|                                                                            : s->me_entry_now[s->mode][a]);
-|            const hc_real (*me)[NVE] = steady ? ME[s->mode] : ME_ENTRY[s->mode][a];
 |            for (c = NX; c < NVE; ++c) v[c] = s->hist[j][c]; /* that sample's inputs (and the 1) */
 |            for (r = 0; r < NX; ++r) {
 |                hc_real acc = 0;
 |                for (c = 0; c < NVE; ++c) acc += me[r][c] * v[c];
 |                tmp[r] = acc;
 |            }
 |            for (r = 0; r < NX; ++r) v[r] = tmp[r];
 |            j = j + 1 < HIST_N ? j + 1 : 0;
 |        }
 |        for (r = 0; r < NX; ++r) target[r] = v[r];
 |    }
 |    s->age = back;
 |}
"""
"""``rerun_from`` (tagged, :func:`_variant`): the back-dated re-run of the estimator, and of the nominal-model one."""

_UPDATE = """\
 |    {
 |        const int i = s->hi;
 |        const int age = s->age;
 |        const int mode = s->mode;
+|        hc_real tmp_n[NX];
+|        /* the estimator of J_m^ (the matrices inertia_models formed at the last fit) and the nominal model's */
+|        const hc_real (*me)[NVE] = (const hc_real (*)[NVE])(age < ENTRY_LEN[mode] ? s->me_entry_now[mode][age]
+|                                                                                  : s->me_now[mode]);
+|        const hc_real (*mn)[NVE] = age < ENTRY_LEN[mode] ? ME_ENTRY[mode][age] : ME[mode];
-|        const hc_real (*me)[NVE] = age < ENTRY_LEN[mode] ? ME_ENTRY[mode][age] : ME[mode];
 |#if HYBRIDCERT_LOAD_SCHEDULE
+|        hc_real blend[NX][NVE], blend_n[NX][NVE];
-|        hc_real blend[NX][NVE];
 |        if (age >= ENTRY_LEN[mode]) {
 |            /* the steady gain's tyre-load schedule on the estimate before this update: G below |T_load^| =
+|             * LOAD_LO, G_loaded from LOAD_LO + LOAD_WIDTH on, M + lam (M_loaded - M) in between; the same lam
+|             * (of the J_m^ estimate, as runtime.py) for the nominal model's */
-|             * LOAD_LO, G_loaded from LOAD_LO + LOAD_WIDTH on, M + lam (M_loaded - M) in between */
 |            const hc_real load = s->ve[I_LOAD];
 |            const hc_real lam = ((load >= 0 ? load : -load) * S_LOAD - LOAD_LO) / LOAD_WIDTH;
 |            s->lam = lam >= (hc_real)1.0 ? (hc_real)1.0 : (lam > 0 ? lam : (hc_real)0.0);
 |            if (lam >= (hc_real)1.0) {
+|                me = (const hc_real (*)[NVE])s->me_loaded_now[mode];
+|                mn = ME_LOADED[mode];
-|                me = ME_LOADED[mode];
 |            } else if (lam > 0) {
+|                const hc_real (*ml)[NVE] = (const hc_real (*)[NVE])s->me_loaded_now[mode];
+|                const hc_real (*mln)[NVE] = ME_LOADED[mode];
-|                const hc_real (*ml)[NVE] = ME_LOADED[mode];
 |                for (r = 0; r < NX; ++r)
 |                    for (c = 0; c < NVE; ++c) {
 |                        blend[r][c] = me[r][c] + lam * (ml[r][c] - me[r][c]);
+|                        blend_n[r][c] = mn[r][c] + lam * (mln[r][c] - mn[r][c]);
 |                    }
 |                me = (const hc_real (*)[NVE])blend;
+|                mn = (const hc_real (*)[NVE])blend_n;
 |            }
 |        }
 |#endif
+|        /* [x^ before this sample's update, this sample's inputs], and the nominal model's x^: for back-dating */
-|        /* [x^ before this sample's update, this sample's inputs]: for back-dating an entry */
 |        for (c = 0; c < NVE; ++c) s->hist[i][c] = s->ve[c];
+|        for (c = 0; c < NX; ++c) s->hist_n[i][c] = s->ven[c];
 |        s->hi = i + 1 < HIST_N ? i + 1 : 0;
+|        if (mode == TRAV) inertia_sample(s); /* the inertia's fit: this traverse sample's T_m and omega_m */
+|        for (c = NX; c < NVE; ++c) s->ven[c] = s->ve[c]; /* the nominal model's update, on the same inputs */
+|        for (r = 0; r < NX; ++r) {
+|            hc_real acc = 0;
+|            for (c = 0; c < NVE; ++c) acc += mn[r][c] * s->ven[c];
+|            tmp_n[r] = acc;
+|        }
+|        for (r = 0; r < NX; ++r) s->ven[r] = tmp_n[r];
 |        for (r = 0; r < NX; ++r) {
 |            hc_real acc = 0;
 |            for (c = 0; c < NVE; ++c) acc += me[r][c] * s->ve[c];
 |            tmp[r] = acc;
 |        }
 |        if (age < AGE_MAX) s->age = age + 1; /* saturates: from NE on every mode uses its steady gain */
 |    }
"""
"""The step's estimator update (the ``$update`` block; tagged, :func:`_variant`): the gain schedule, the history
row, the estimator's product, and with the motor inertia the fit's sample and the nominal-model estimator's
update."""


def _variant(block: str, inertia: bool) -> str:
    """One variant of a tagged C block (:data:`_RERUN_FROM`, :data:`_UPDATE`).

    Parameters
    ----------
    block : str
        Lines of the form ``tag|C line``: tag ``" "`` in both variants, ``"+"`` only with the motor inertia,
        ``"-"`` only without it.
    inertia : bool
        Whether the packed observer identifies the motor inertia (``motor_inertia``).

    Returns
    -------
    str
        The C lines of that variant, tags removed, each ending in a newline.

    Raises
    ------
    ValueError
        A line without a known tag (the block is malformed).
    """
    keep = " +" if inertia else " -"
    lines = []
    for line in block.splitlines():
        if line[1:2] != "|" or line[:1] not in " +-":
            raise ValueError(f"untagged line in a C block: {line!r}")
        if line[0] in keep:
            lines.append(line[2:] + "\n")
    return "".join(lines)


_BAND_OUT = "    band_and_std(s, out->T_hs_N_m, &out->T_hs_band_N_m, &out->T_hs_std_N_m);"

# ---------------------------------------------------------------------------------------------------------------
# the motor inertia identified in the traverse (``motor_inertia``): emitted only for a packed observer with
# ``inertia`` (its lines in the estimator update and the re-run are the "+" lines of _UPDATE and _RERUN_FROM)

_INERTIA_DEFINES = Template("""\
#define HYBRIDCERT_MOTOR_INERTIA 1 /* the motor inertia is identified in the traverse (motor_inertia) */
#define HYBRIDCERT_ENTRY_DIM $ne_dim /* HYBRIDCERT_ENTRY_MAX, at least 1 */
#define HYBRIDCERT_JM_FIFO $fifo /* trim_end_samples + 1: the fit's delay line */
""")

_INERTIA_STATE = Template("""\
    /* the motor inertia identified in the traverse (motor_inertia); the fit in double whatever the
     * real type (its centred sums cancel) */
    hybridcert_real ven[HYBRIDCERT_NX + 6]; /* the estimator of the gain file's own (nominal) model, [x~, u, y~, 1] */
    hybridcert_real hist_n[HYBRIDCERT_HIST_N][HYBRIDCERT_NX]; /* ring of its x~ before each sample's update */
    double jm_theta; /* 1 / J_m^, the inertia the estimators run */
    double jm_info; /* its information */
    int jm_count; /* samples of this traverse (saturates at 2^30) */
    double jm_I; /* the trapezoidal integral of the measured T_m - b_m omega_m over this traverse */
    double jm_T0; /* the last traverse sample's T_m and omega_m */
    double jm_w0;
    double jm_fifo_w[HYBRIDCERT_JM_FIFO]; /* the last trim_end + 1 samples' omega_m and I */
    double jm_fifo_I[HYBRIDCERT_JM_FIFO];
    double jm_fifo_t[HYBRIDCERT_JM_FIFO]; /* and the sample's time since the traverse's start [s] */
    int jm_fifo_in[HYBRIDCERT_JM_FIFO]; /* 1: the sample is past the trim at the traverse's start */
    int jm_fi; /* the next slot to write (then the oldest) */
    long jm_n; /* samples in the sums */
    double jm_sI; /* sum I, sum I^2, sum omega_m, sum omega_m I, sum omega_m^2 */
    double jm_sII;
    double jm_sw;
    double jm_swI;
    double jm_sww;
    double jm_st; /* sum t, sum t^2 (the friction's bias bound) */
    double jm_stt;
    /* the estimator of J_m^: the packed matrices plus s times their change to the interval's end (at each fit) */
    hybridcert_real me_now[3][HYBRIDCERT_NX][HYBRIDCERT_NX + 6];
    hybridcert_real me_entry_now[3][HYBRIDCERT_ENTRY_DIM][HYBRIDCERT_NX][HYBRIDCERT_NX + 6];
$loaded_now""")

_INERTIA_LOADED_STATE = "    hybridcert_real me_loaded_now[3][HYBRIDCERT_NX][HYBRIDCERT_NX + 6];\n"

_INERTIA_ESTIMATE = "    hybridcert_real J_m_hat_kg_m2; /* the motor inertia the estimators run [kg m^2] */\n"

_INERTIA_CONSTANTS = Template("""\
/* the motor inertia (motor_inertia): the packed change of each mode's estimator to the interval's ends,
 * [A_end - A | B_end - B | 0 | 0], and the fit's constants */
static const hc_real DME_LOW[3][NX][NVE] = {
$dme_low
};
static const hc_real DME_HIGH[3][NX][NVE] = {
$dme_high
};
static const hc_real THETA_NOMINAL = $theta_nominal; /* 1 / J_m, nominal */
static const hc_real THETA_LOW = $theta_low; /* 1 / J_m at the interval's lower end (the largest) */
static const hc_real THETA_HIGH = $theta_high; /* 1 / J_m at its upper end */
static const hc_real PRIOR_INFORMATION = $prior_information; /* 1 / var of the prior on 1 / J_m */
static const hc_real B_M = $b_m; /* the motor's viscous friction [N m s/rad] */
static const hc_real B_M_UNCERTAINTY = $b_m_uncertainty; /* the most it may be off [N m s/rad] */
static const hc_real INFO_PER_SUM = $information_per_sum; /* 1 / sigma_omega_m^2 */
static const hc_real FORGETTING = $forgetting; /* the earlier information's weight per traverse */
static const int TRIM_START = $trim_start; /* samples left out at a traverse's start */
static const int TRIM_END = $trim_end; /* and at its end (the FIFO's delay) */
static const long MIN_SAMPLES = $min_samples; /* the fewest a fit uses */
#define JM_FIFO HYBRIDCERT_JM_FIFO
""")

_INERTIA_FUNCTIONS = Template("""\
/* The motor inertia identified in the traverse (runtime.py _inertia_*): per traverse the least-squares fit
 * omega_m = a + theta I, I the trapezoidal integral of the measured T_m - B_M omega_m, over the samples past the
 * first TRIM_START, each once TRIM_END later samples are in the traverse too; at the switch out of the traverse
 * its information is added to the earlier estimate's (weighted by FORGETTING), the estimate clipped to
 * [THETA_HIGH, THETA_LOW]; a fit whose residuals are not the sensor noise is left out. */
static void inertia_traverse_reset(hybridcert_observer_state *s)
{
    int k;
    s->jm_count = 0;
    s->jm_I = 0;
    s->jm_T0 = 0;
    s->jm_w0 = 0;
    for (k = 0; k < JM_FIFO; ++k) {
        s->jm_fifo_w[k] = 0;
        s->jm_fifo_I[k] = 0;
        s->jm_fifo_t[k] = 0;
        s->jm_fifo_in[k] = 0;
    }
    s->jm_fi = 0;
    s->jm_n = 0;
    s->jm_sI = 0;
    s->jm_sII = 0;
    s->jm_sw = 0;
    s->jm_swI = 0;
    s->jm_sww = 0;
    s->jm_st = 0;
    s->jm_stt = 0;
}

/* The estimators of 1 / J_m^ = jm_theta (runtime.py _inertia_models): every packed estimator matrix plus frac
 * times its change to the interval's end on the estimate's side (frac its fraction of the way in 1 / J_m),
 * formed element by element as numpy does; only at a fit (and the start), not per sample. */
static void inertia_models(hybridcert_observer_state *s)
{
    const hc_real theta = s->jm_theta;
    const hc_real (*dm)[NX][NVE];
    hc_real span, frac;
    int m, j, r, c;
    if (theta >= THETA_NOMINAL) {
        span = THETA_LOW - THETA_NOMINAL;
        dm = DME_LOW;
        frac = span > 0 ? (theta - THETA_NOMINAL) / span : (hc_real)0.0;
    } else {
        span = THETA_NOMINAL - THETA_HIGH;
        dm = DME_HIGH;
        frac = span > 0 ? (THETA_NOMINAL - theta) / span : (hc_real)0.0;
    }
    for (m = 0; m < 3; ++m)
        for (r = 0; r < NX; ++r)
            for (c = 0; c < NVE; ++c) {
                const hc_real d = dm[m][r][c];
                s->me_now[m][r][c] = ME[m][r][c] + frac * d;
                for (j = 0; j < NE_DIM; ++j) s->me_entry_now[m][j][r][c] = ME_ENTRY[m][j][r][c] + frac * d;
$loaded_models            }
}

/* The start: the nominal inertia with the prior's information, the file's models, the nominal-model estimator
 * at 0 (set by start() at the first sample). */
static void inertia_reset(hybridcert_observer_state *s)
{
    int r, c;
    for (c = 0; c < NVE; ++c) s->ven[c] = 0;
    s->ven[NVE - 1] = 1; /* the constant 1 the offset column F d0 multiplies */
    for (r = 0; r < HIST_N; ++r)
        for (c = 0; c < NX; ++c) s->hist_n[r][c] = 0;
    s->jm_theta = THETA_NOMINAL;
    s->jm_info = PRIOR_INFORMATION;
    inertia_models(s); /* at the nominal inertia: frac = 0, the packed matrices */
    inertia_traverse_reset(s);
}

/* One traverse sample of the fit (before the update, on the sample's scaled measurements in ve): the integral,
 * then the sample into the delay line of TRIM_END + 1; the oldest leaves it into the sums. */
static void inertia_sample(hybridcert_observer_state *s)
{
    const double T = (double)s->ve[NX + 2] / (double)SY_INV[0];
    const double w = (double)s->ve[NX + 3] / (double)SY_INV[1];
    const int k = s->jm_count;
    const int p = s->jm_fi;
    if (k > 0) s->jm_I += (double)TS * (0.5 * (T + s->jm_T0) - (double)B_M * 0.5 * (w + s->jm_w0));
    s->jm_T0 = T;
    s->jm_w0 = w;
    if (k < (1 << 30)) s->jm_count = k + 1;
    s->jm_fifo_w[p] = w;
    s->jm_fifo_I[p] = s->jm_I;
    s->jm_fifo_t[p] = (double)k * (double)TS;
    s->jm_fifo_in[p] = k >= TRIM_START;
    s->jm_fi = p + 1 < JM_FIFO ? p + 1 : 0;
    if (k >= TRIM_END) { /* TRIM_END + 1 samples in the line: the oldest (sample k - TRIM_END) leaves it */
        const int o = s->jm_fi;
        if (s->jm_fifo_in[o]) {
            const double wo = s->jm_fifo_w[o], Io = s->jm_fifo_I[o];
            s->jm_n += 1;
            s->jm_sI += Io;
            s->jm_sII += Io * Io;
            s->jm_sw += wo;
            s->jm_swI += wo * Io;
            s->jm_sww += wo * wo;
            s->jm_st += s->jm_fifo_t[o];
            s->jm_stt += s->jm_fifo_t[o] * s->jm_fifo_t[o];
        }
    }
}

/* The end of a traverse (runtime.py _inertia_fit): the least-squares 1 / J_m of its samples, combined with the
 * earlier estimate by information, clipped; then the estimators' models move to the estimate. */
static void inertia_fit(hybridcert_observer_state *s)
{
    const long n = s->jm_n;
    double nr, Sxx, Sxy, Syy, Stt, theta_fit, sse, info_fit, bias;
    if (n < MIN_SAMPLES) return;
    nr = (double)n;
    Sxx = s->jm_sII - s->jm_sI * s->jm_sI / nr;
    if (!(Sxx > 0)) return;
    Sxy = s->jm_swI - s->jm_sI * s->jm_sw / nr;
    Syy = s->jm_sww - s->jm_sw * s->jm_sw / nr;
    theta_fit = Sxy / Sxx;
    sse = Syy - Sxy * theta_fit;
    sse = sse > 0 ? sse : (double)0.0;
    /* the sensor noise's information and the friction's uncertainty as a bias bound */
    Stt = s->jm_stt - s->jm_st * s->jm_st / nr;
    Stt = Stt > 0 ? Stt : (double)0.0;
    bias = theta_fit * B_M_UNCERTAINTY * s->jm_sw / nr;
    info_fit = (double)1.0 / ((double)1.0 / (Sxx * INFO_PER_SUM) + bias * bias * Stt / Sxx);
    /* residuals of the sensor noise (at most 3 sigma rms: no sample in contact) and a positive 1 / J_m */
    if (sse * INFO_PER_SUM <= (double)9.0 * (double)(n - 2) && theta_fit > 0) {
        const double prior = (double)FORGETTING * s->jm_info;
        double theta = (prior * s->jm_theta + info_fit * theta_fit) / (prior + info_fit);
        if (theta < (double)THETA_HIGH) theta = (double)THETA_HIGH;
        if (theta > (double)THETA_LOW) theta = (double)THETA_LOW;
        s->jm_theta = theta;
        s->jm_info = prior + info_fit;
        inertia_models(s);
    }
}

""")

_INERTIA_LOADED_MODELS = ("                s->me_loaded_now[m][r][c] = ME_LOADED[m][r][c] + frac * d;\n")

_INERTIA_INIT = "    inertia_reset(s);\n"
_INERTIA_START = "    for (r = 0; r < NX; ++r) s->ven[r] = x0[r];\n"
_INERTIA_GAP = "        s->ven[I_HS] = 0;\n"
_INERTIA_IMPACT = "        if (s->backdate >= 0) s->ven[I_HS] = impact_torque(s->ven);\n"
_INERTIA_SWITCH = """\
    if (s->mode == TRAV) inertia_fit(s); /* the end of a traverse: the inertia's fit */
    inertia_traverse_reset(s);
"""

_INERTIA_BAND_OUT = """\
    {
        /* the band of the file's own-model estimator (beside it) plus the two T_hs^'s difference: |T_hs - T_hs^| <=
         * |T_hs - T_hs^_nominal| + |T_hs^_nominal - T_hs^| (runtime.py _band_out) */
        const hc_real T_n = s->mode == TRAV ? (hc_real)0.0 : s->ven[I_HS] * SX[I_HS];
        const hc_real d = out->T_hs_N_m - T_n;
        band_and_std(s, T_n, &out->T_hs_band_N_m, &out->T_hs_std_N_m);
        out->T_hs_band_N_m += d >= 0 ? d : -d;
    }
    out->J_m_hat_kg_m2 = (hc_real)1.0 / s->jm_theta;"""


def _real_or_inf(value: float) -> str:
    """:func:`_num`, and ``(hc_real)INFINITY`` for +inf (the prior's information of a zero-width interval)."""
    return "(hc_real)INFINITY" if value == math.inf else _num(value)


def _inertia_values(packed: PackedObserver, ne_dim: int) -> dict[str, str]:
    """The template values of the motor inertia's identification: empty (and the plain band output) without
    ``motor_inertia`` (the estimator update and re-run are :func:`_variant`'s, in :func:`generate`)."""
    c = packed.inertia
    if c is None:
        return {"inertia_defines": "", "inertia_state": "", "inertia_estimate": "", "inertia_constants": "",
                "inertia_functions": "", "inertia_init": "", "inertia_start": "", "inertia_gap": "",
                "inertia_impact": "", "inertia_switch": "", "band_out": _BAND_OUT}
    loaded = packed.load_schedule is not None
    return {
        "inertia_defines": _INERTIA_DEFINES.substitute(ne_dim=ne_dim, fifo=c.trim_end + 1),
        "inertia_state": _INERTIA_STATE.substitute(loaded_now=_INERTIA_LOADED_STATE if loaded else ""),
        "inertia_estimate": _INERTIA_ESTIMATE,
        "inertia_constants": _INERTIA_CONSTANTS.substitute(
            dme_low=_per_mode(c.dMe_low), dme_high=_per_mode(c.dMe_high), theta_nominal=_num(c.theta_nominal),
            theta_low=_num(c.theta_low), theta_high=_num(c.theta_high),
            prior_information=_real_or_inf(c.prior_information), b_m=_num(c.b_m),
            b_m_uncertainty=_num(c.b_m_uncertainty),
            information_per_sum=_num(c.information_per_sum), forgetting=_num(c.forgetting),
            trim_start=int(c.trim_start), trim_end=int(c.trim_end), min_samples=int(c.min_samples)),
        "inertia_functions": _INERTIA_FUNCTIONS.substitute(loaded_models=_INERTIA_LOADED_MODELS if loaded else ""),
        "inertia_init": _INERTIA_INIT, "inertia_start": _INERTIA_START, "inertia_gap": _INERTIA_GAP,
        "inertia_impact": _INERTIA_IMPACT, "inertia_switch": _INERTIA_SWITCH, "band_out": _INERTIA_BAND_OUT,
    }

_HARNESS = r"""/* Test/benchmark harness: stdin = n x 5 doubles [T_m_ref, T_m, omega_m, omega_w, p_FW] (native binary),
 * stdout = n x 5 doubles [mode, T_hs, theta_b, residual_contact, residual_traverse].
 * argv[1]: initial mode (-1 auto); argv[2]: repetitions for timing (ns per step printed on stderr). */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "hybridcert_observer.h"

int main(int argc, char **argv)
{
    size_t cap = 1 << 16, n = 0, k, got;
    double *in = malloc(cap * 5 * sizeof(double)), *res;
    int mode = argc > 1 ? atoi(argv[1]) : -1, reps = argc > 2 ? atoi(argv[2]) : 0, rep;
    hybridcert_observer_state s;
    hybridcert_observer_estimate e;
    volatile double sink = 0;
    if (!in) return 2;
    while ((got = fread(in + 5 * n, 5 * sizeof(double), cap - n, stdin)) > 0) {
        n += got;
        if (n == cap) {
            double *more = realloc(in, 2 * cap * 5 * sizeof(double));
            if (!more) return 2;
            in = more;
            cap *= 2;
        }
    }
    res = malloc((n ? n : 1) * 5 * sizeof(double));
    if (!res) return 2;
    hybridcert_observer_init(&s, mode);
    for (k = 0; k < n; ++k) {
        const double *m = in + 5 * k;
        hybridcert_observer_step(&s, (hybridcert_real)m[0], (hybridcert_real)m[1], (hybridcert_real)m[2],
                                 (hybridcert_real)m[3], (hybridcert_real)m[4], &e);
        res[5 * k] = e.mode;
        res[5 * k + 1] = e.T_hs_N_m;
        res[5 * k + 2] = e.theta_b_rad;
        res[5 * k + 3] = e.residual_contact;
        res[5 * k + 4] = e.residual_traverse;
    }
    if (reps > 0 && n > 0) {
        struct timespec t0, t1;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        for (rep = 0; rep < reps; ++rep) {
            hybridcert_observer_init(&s, mode);
            for (k = 0; k < n; ++k) {
                const double *m = in + 5 * k;
                hybridcert_observer_step(&s, (hybridcert_real)m[0], (hybridcert_real)m[1], (hybridcert_real)m[2],
                                         (hybridcert_real)m[3], (hybridcert_real)m[4], &e);
                sink += e.T_hs_N_m;
            }
        }
        clock_gettime(CLOCK_MONOTONIC, &t1);
        fprintf(stderr, "%.3f\n", ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / ((double)n * reps));
    }
    fwrite(res, 5 * sizeof(double), n, stdout);
    free(in);
    free(res);
    return sink == 12345.678 ? 1 : 0;
}
"""


def harness_source() -> str:
    """A small C main for tests and benchmarks (binary doubles in on stdin, estimates out on stdout)."""
    return _HARNESS


_BATCH = r"""/* A whole log in one call: hybridcert_observer_step over n samples, from hybridcert_observer_init.
 * Inputs: five arrays of n doubles; outputs: n modes, six arrays of n doubles and, unless NULL, the n x NX
 * estimate x_hat (row major, physical units). Loaded by observer/c_engine.py with ctypes. */
#include <stddef.h>
#include "hybridcert_observer.h"

int hybridcert_observer_nx(void);
void hybridcert_observer_run(int initial_mode, long long n, const double *T_m_ref_N_m, const double *T_m_N_m,
                             const double *omega_m_rad_s, const double *omega_w_rad_s, const double *p_FW_Pa,
                             signed char *mode, double *T_hs_N_m, double *theta_b_rad, double *residual_contact,
                             double *residual_traverse, double *T_hs_band_N_m, double *T_hs_std_N_m,
                             double *x_hat);

int hybridcert_observer_nx(void)
{
    return HYBRIDCERT_NX;
}

void hybridcert_observer_run(int initial_mode, long long n, const double *T_m_ref_N_m, const double *T_m_N_m,
                             const double *omega_m_rad_s, const double *omega_w_rad_s, const double *p_FW_Pa,
                             signed char *mode, double *T_hs_N_m, double *theta_b_rad, double *residual_contact,
                             double *residual_traverse, double *T_hs_band_N_m, double *T_hs_std_N_m,
                             double *x_hat)
{
    hybridcert_observer_state s;
    hybridcert_observer_estimate e;
    long long k;
    int j;
    hybridcert_observer_init(&s, initial_mode);
    for (k = 0; k < n; ++k) {
        hybridcert_observer_step(&s, (hybridcert_real)T_m_ref_N_m[k], (hybridcert_real)T_m_N_m[k],
                                 (hybridcert_real)omega_m_rad_s[k], (hybridcert_real)omega_w_rad_s[k],
                                 (hybridcert_real)p_FW_Pa[k], &e);
        mode[k] = (signed char)e.mode;
        T_hs_N_m[k] = e.T_hs_N_m;
        theta_b_rad[k] = e.theta_b_rad;
        residual_contact[k] = e.residual_contact;
        residual_traverse[k] = e.residual_traverse;
        T_hs_band_N_m[k] = e.T_hs_band_N_m;
        T_hs_std_N_m[k] = e.T_hs_std_N_m;
        if (x_hat != NULL) {
            double *row = x_hat + k * HYBRIDCERT_NX;
            for (j = 0; j < HYBRIDCERT_NX; ++j) row[j] = e.x_hat[j];
        }
    }
}
"""

BATCH_FUNCTION = "hybridcert_observer_run"
"""The C entry point of :func:`batch_source`: the whole log in one call."""


def batch_source() -> str:
    """C99 source of ``hybridcert_observer_run``: the generated step over a whole log, in one call.

    It includes ``hybridcert_observer.h`` and calls only the generated ``hybridcert_observer_init`` and
    ``hybridcert_observer_step``; compiled with them into a shared library, it is the replay's C engine
    (:mod:`observer.c_engine`). ``hybridcert_observer_nx()`` returns ``HYBRIDCERT_NX``, the row length of
    ``x_hat``, for the caller to check.

    Returns
    -------
    str
        The source text (the same for every gain file).
    """
    return _BATCH


def _rows(M: np.ndarray, indent: str) -> str:
    return ",\n".join(indent + "{" + ", ".join(_num(v) for v in row) + "}" for row in M)


def _per_mode(mats: dict[str, np.ndarray]) -> str:
    return ",\n".join("    {\n" + _rows(mats[label], "        ") + "\n    }" for label in MODE_LABELS)


def _entry_schedule(packed: PackedObserver, ne_dim: int) -> str:
    """``ME_ENTRY[3][NE_DIM]``: each mode's schedule, padded (never read: age < ENTRY_LEN) with its steady matrix."""
    def slot(label: str, j: int) -> np.ndarray:
        entry = packed.Me_entry[label]
        return entry[j] if j < len(entry) else packed.Me[label]

    return ",\n".join(
        "    {\n" + ",\n".join("        {\n" + _rows(slot(label, j), "            ") + "\n        }"
                              for j in range(ne_dim)) + "\n    }"
        for label in MODE_LABELS)


def _load_schedule(packed: PackedObserver) -> str:
    sched = packed.load_schedule
    if sched is None:  # no G_loaded in the gain file: the steady gain is G at every load
        return "/* no G_loaded in the gain file: HYBRIDCERT_LOAD_SCHEDULE is 0, the steady gain is G */\n"
    nx, nve = packed.n_x, packed.n_x + 6
    return (
        "/* the steady gain under tyre load [A - G_loaded C | B | G_loaded | F d0] per mode, and its schedule */\n"
        f"static const hc_real ME_LOADED[3][{nx}][{nve}] = {{\n{_per_mode(packed.Me_loaded)}\n}};\n"
        f"static const int I_LOAD = {sched.i_T_load};\n"
        f"static const hc_real S_LOAD = {_num(sched.S_T_load)}; /* S_x[I_LOAD] */\n"
        f"static const hc_real LOAD_LO = {_num(sched.low_N_m)}; /* |T_load^| [N m] where the blend starts */\n"
        f"static const hc_real LOAD_WIDTH = {_num(sched.width_N_m)}; /* high - low [N m] */\n"
    )


def _check_packing(packed: PackedObserver) -> None:
    """The C loops' bounds: every packed matrix is [state | u | y~ | offset]."""
    nx, ng = packed.n_x, packed.n_generator
    mats = [*packed.Me.values(), *(M for e in packed.Me_entry.values() for M in e), *packed.Me_loaded.values()]
    if packed.inertia is not None:
        mats += [*packed.inertia.dMe_low.values(), *packed.inertia.dMe_high.values()]
    if packed.Mg.shape != (ng, ng + 6) or any(M.shape != (nx, nx + 6) for M in mats):
        raise ValueError("the packed matrices are not [state | u | y~ | offset]: codegen is out of date")


def _band_values(packed: PackedObserver) -> dict[str, Any]:
    """The template values of the T_hs error band's tables (padded to the longest with each one's last entry)."""
    b = packed.band
    if b is None:
        zeros = ", ".join("{0}" for _ in MODE_LABELS)
        return {"has_band": 0, "band_n": 1, "band_len": "1, 1, 1", "band": zeros, "std": zeros,
                "std_loaded": "0, 0, 0", "steady_age": "0, 0, 0", "band_window": "0",
                "hold": 0, "band_loss_step": "0", "band_loss_margin": "0"}
    n = max(max(len(b.band[k]), len(b.std[k])) for k in MODE_LABELS)

    def padded(tables: dict[str, tuple[float, ...]]) -> str:
        rows = []
        for k in MODE_LABELS:
            t = list(tables[k]) + [tables[k][-1]] * (n - len(tables[k]))
            rows.append("{" + ", ".join(_num(v) for v in t) + "}")
        return ", ".join(rows)

    for k in MODE_LABELS:
        if len(b.band[k]) != len(b.std[k]):
            raise ValueError(f"error_band: the band and std tables of {k} differ in length")
    return {"has_band": 1, "band_n": n, "band_len": ", ".join(str(len(b.band[k])) for k in MODE_LABELS),
            "band": padded(b.band), "std": padded(b.std),
            "std_loaded": ", ".join(_num(b.std_loaded[k]) for k in MODE_LABELS),
            "steady_age": ", ".join(str(b.steady_age[k]) for k in MODE_LABELS),
            "band_window": _num(b.traverse_window_N_m), "hold": b.after_samples + 1,
            "band_loss_step": _num(b.loss_step_N_m), "band_loss_margin": _num(b.loss_margin_N_m)}


def generate(packed: PackedObserver, real: str = "double") -> dict[str, str]:
    """The C99 observer of one packed observer: the generated files' text, by name.

    Parameters
    ----------
    packed : PackedObserver
        The arrays, constants and options the step runs (:func:`~hybridcert.observer.packed.pack`); the C code
        reads nothing else.
    real : str
        The C real type, ``"double"`` (equal to the numpy runtime to rounding) or ``"float"``.

    Returns
    -------
    dict of str to str
        ``hybridcert_observer.h`` and ``hybridcert_observer.c``.

    Raises
    ------
    ValueError
        An unknown real type, a non-finite constant, or packed matrices of another layout.
    """
    if real not in REAL_TYPES:
        raise ValueError(f"real type must be one of {', '.join(REAL_TYPES)} (got {real!r})")
    _check_packing(packed)
    nx, ng, options, guard = packed.n_x, packed.n_generator, packed.options, packed.guard
    entry_len = packed.entry_lengths
    entry_max = max(entry_len)
    ne_dim = max(1, entry_max)
    alpha = packed.backlash_half_gap_rad
    inertia = packed.inertia is not None
    values = {
        "source": Path(packed.source).name.replace("*/", "* /"),
        "real": real, "sqrt": "sqrt" if real == "double" else "sqrtf", "pow": "pow" if real == "double" else "powf",
        "ng": ng, "nx": nx, "nc": packed.n_contact, "gN": guard.filter_samples,
        "entry_max": entry_max, "ne_dim": ne_dim, "entry_len": ", ".join(str(n) for n in entry_len),
        "state_names": ", ".join(packed.state_names), "mode_names": ", ".join(f'"{m}"' for m in MODE_LABELS),
        "options": ", ".join(f"{k}={v}" for k, v in asdict(options).items()),
        "Mg": _matrix("MG", packed.Mg), "Cg": _matrix("CG", packed.Cg),
        "Me": "/* the steady estimator [A - G C | B | G | F d0] per mode (F d0: the known mean load rate) */\n"
              f"static const hc_real ME[3][{nx}][{nx + 6}] = {{\n{_per_mode(packed.Me)}\n}};",
        "Me_entry": "/* the entry gain schedule [A - G_entry[j] C | B | G_entry[j] | F d0] per mode, padded to NE_DIM"
                    " */\n"
                    f"static const hc_real ME_ENTRY[3][NE_DIM][{nx}][{nx + 6}] = {{\n"
                    f"{_entry_schedule(packed, ne_dim)}\n}};",
        "Me_loaded": _load_schedule(packed), "load_schedule": 0 if packed.load_schedule is None else 1,
        "Wc": _matrix("WC", packed.W_contact), "Wt": _matrix("WT", packed.W_traverse),
        "sy": ", ".join(_num(v) for v in packed.S_y_inv), "sx": ", ".join(_num(v) for v in packed.S_x),
        "sigma_c": _num(packed.sigma_contact), "sigma_t": _num(packed.sigma_traverse),
        "alpha": _num(alpha), "alpha_flank": _num(alpha * (1 - 1e-9)), "kb": _num(packed.T_hb_N_m_per_Pa),
        "Ts": _num(packed.sample_time_s), "sx1_over_i": _num(packed.omega_m_per_gear_scale),
        "sx2": _num(packed.omega_w_scale), "S_hs": _num(guard.S_T_hs), "impact_c": _num(packed.impact_c),
        "a1": _num(guard.a_omega_m), "a2": _num(guard.a_omega_w), "gmin": _num(guard.min_margin_N_m),
        "gmax": _num(guard.max_margin_N_m), "gfactor": _num(guard.noise_factor),
        "gtheta": _num(guard.theta_margin_rad), "gvar_a": _num(guard.noise_weight),
        "inv_sqrt6": _num(1.0 / math.sqrt(6.0)), "i_hs": guard.i_T_hs, "glag_n": guard.lag_samples,
        "i_wm": packed.i_omega_m, "i_ww": packed.i_omega_w,
        "i_y0": packed.output_states[0], "i_y1": packed.output_states[1], "i_y2": packed.output_states[2],
        "confirm": int(options.confirm_samples), "retro": 1 if options.retro_date_theta_b else 0,
        "relax_n": _num(packed.relax_samples), "relax_a": _num(packed.relax_decay),
        "impact_ev": _num(packed.impact_evidence), "alpha_impact": _num(alpha - packed.impact_window_rad),
        "impact_timeout": packed.impact_timeout_samples, "impact_backdate": packed.impact_backdate_samples,
        "hist_n": packed.history_rows, "age_max": packed.age_cap,
        "rerun_from": _variant(_RERUN_FROM, inertia), "update": _variant(_UPDATE, inertia),
        **_band_values(packed), **_inertia_values(packed, ne_dim),
    }
    return {HEADER_FILE: _HEADER.substitute(values), SOURCE_FILE: _SOURCE.substitute(values)}


def write_c_observer(packed: PackedObserver, out_dir: str | Path, real: str = "double") -> list[Path]:
    """Write the generated files into ``out_dir`` (created).

    Parameters
    ----------
    packed : PackedObserver
        What to generate (:func:`~hybridcert.observer.packed.pack`).
    out_dir : str or pathlib.Path
        The folder.
    real : str
        ``"double"`` or ``"float"``.

    Returns
    -------
    list of pathlib.Path
        The header's and the source's paths.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, text in generate(packed, real).items():
        path = out_dir / name
        path.write_text(text, encoding="utf-8")
        paths.append(path)
    return paths
