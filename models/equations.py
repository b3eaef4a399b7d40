"""The powertrain's equations (paper Eqs. 1-9 with docs/design.md §2's corrections), written once, symbolically.

Each function takes CasADi expressions and returns one. They are shared by the nonlinear plant
(:mod:`.plant`) and by the per-mode affine models (:mod:`.mode_models`), which are obtained from them by
``casadi.jacobian`` and never typed by hand.

Per driven wheel (docs/design.md §2):

.. math::

    \\tau_m \\dot T_m &= T_{m,ref} - T_m \\\\
    J_m \\dot\\omega_m &= T_m - b_m \\omega_m - \\frac{n_{hs}}{\\eta\\, i} T_{hs} \\\\
    J_w \\dot\\omega_w &= T_{hs} - b_w \\omega_w - T_{hb} - T_{load}, \\qquad T_{load} = r F_x \\\\
    \\dot\\theta_d &= \\omega_m / i - \\omega_w

The gearbox efficiency :math:`\\eta` is a constant torque-loss factor on the reflected shaft torque (a
direction-dependent loss would make the modes non-affine); with :math:`\\eta = 1`, :math:`n_{hs} = 2` these are the
paper's Eqs. (1)-(7) with the paper's lumped :math:`J_v = n_{hs} J_w`, :math:`b_v = n_{hs} b_w`.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from hybridcert.models.parameters import GRAVITY_M_PER_S2, PowertrainParams


@dataclass(frozen=True)
class Constants:
    """The scalars of the equations, in the paper's letters, taken from a validated parameter set."""

    tau_m: float
    J_m: float
    b_m: float
    T_max: float
    P_max: float
    i: float
    eta: float
    alpha: float
    n: int
    k: float
    c: float
    J_w: float
    b_w: float
    r: float
    m: float
    C_d: float
    A_f: float
    f_r: float
    rho_air: float
    F_z: float
    B: float
    C: float
    D: float
    E: float
    v_floor: float
    brake_gain: float  # T_hb = brake_gain * p_FW (Eq. 8)
    valve_gain: float  # dp_FW/dt = valve_gain * sgn(dp) sqrt(|dp|) (Eq. 9)
    p_reg: float

    @classmethod
    def from_params(cls, p: PowertrainParams) -> Constants:
        b = p.brake
        brake_gain = 2.0 * b.pad_friction_coefficient * ca.pi * b.piston_radius_m**2 * b.effective_radius_m
        valve_gain = (
            b.wheel_cylinder_stiffness_N_per_m
            / (ca.pi**2 * b.piston_radius_m**4)
            * b.valve_flow_coefficient
            * b.valve_area_m2
            * (2.0 / b.fluid_density_kg_per_m3) ** 0.5
        )
        n = p.driveline.half_shaft_count
        return cls(
            tau_m=p.motor.time_constant_s,
            J_m=p.motor.inertia_kg_m2,
            b_m=p.motor.viscous_friction_N_m_s_per_rad,
            T_max=p.motor.max_torque_N_m,
            P_max=p.motor.peak_power_W,
            i=p.driveline.gear_ratio,
            eta=p.driveline.efficiency,
            alpha=p.driveline.backlash_half_gap_rad,
            n=n,
            k=p.driveline.half_shaft_stiffness_N_m_per_rad,
            c=p.driveline.half_shaft_damping_N_m_s_per_rad,
            J_w=p.wheel.inertia_kg_m2,
            b_w=p.wheel.viscous_friction_N_m_s_per_rad,
            r=p.wheel.radius_m,
            m=p.vehicle.mass_kg,
            C_d=p.vehicle.drag_coefficient,
            A_f=p.vehicle.frontal_area_m2,
            f_r=p.vehicle.rolling_resistance_coefficient,
            rho_air=p.vehicle.air_density_kg_per_m3,
            F_z=p.vehicle.mass_kg * GRAVITY_M_PER_S2 * p.vehicle.front_axle_load_fraction / n,
            B=p.tyre.B,
            C=p.tyre.C,
            D=p.tyre.D,
            E=p.tyre.E,
            v_floor=p.tyre.slip_speed_floor_m_s,
            brake_gain=float(brake_gain),
            valve_gain=float(valve_gain),
            p_reg=b.pressure_regularisation_Pa,
        )


def motor_torque_rate(T_m, T_m_ref, K: Constants):
    """Eq. (1): first-order torque lag."""
    return (T_m_ref - T_m) / K.tau_m


def motor_torque_limit(T_m_ref, omega_m, K: Constants):
    """The inverter's limit: |T| <= min(T_max, P_max / |omega_m|)."""
    limit = ca.fmin(K.T_max, K.P_max / ca.fmax(ca.fabs(omega_m), 1e-6))
    return ca.fmin(ca.fmax(T_m_ref, -limit), limit)


def motor_acceleration(T_m, omega_m, T_hs, K: Constants):
    """Eq. (2), with the efficiency (docs/design.md §2): J_m dw_m = T_m - b_m w_m - n T_hs / (eta i)."""
    return (T_m - K.b_m * omega_m - K.n * T_hs / (K.eta * K.i)) / K.J_m


def wheel_acceleration(T_hs, omega_w, T_hb, T_load, K: Constants):
    """Eq. (7), per driven wheel: J_w dw_w = T_hs - b_w w_w - T_hb - T_load."""
    return (T_hs - K.b_w * omega_w - T_hb - T_load) / K.J_w


def twist_rate(omega_m, omega_w, K: Constants):
    """d(theta_d)/dt = omega_m / i - omega_w (Eqs. 4-5)."""
    return omega_m / K.i - omega_w


def contact_shaft_torque(theta_d, omega_m, omega_w, side: int, K: Constants):
    """Eq. (3) in contact (theta_b = side * alpha): T_hs = k (theta_d - theta_b) + c (omega_m / i - omega_w)."""
    return K.k * (theta_d - side * K.alpha) + K.c * twist_rate(omega_m, omega_w, K)


def traverse_backlash_rate(theta_d, theta_b, omega_m, omega_w, K: Constants):
    """Eq. (6) inside the gap: theta_b' = theta_d' + (k/c)(theta_d - theta_b), i.e. T_hs = 0 exactly.

    With c = 0 (the classic dead zone, T_hs = k dz(theta_d, alpha)) the gap side follows the twist exactly,
    theta_b = theta_d, so theta_b' = theta_d'.
    """
    rate = twist_rate(omega_m, omega_w, K)
    if K.c == 0.0:
        return rate
    return rate + (K.k / K.c) * (theta_d - theta_b)


def brake_torque(p_FW, K: Constants):
    """Eq. (8): T_hb = 2 mu_b pi r_FW^2 r_b p_FW (per wheel)."""
    return K.brake_gain * p_FW


def wheel_cylinder_pressure_rate(p_FW, p_MC, K: Constants):
    """Eq. (9) with the valve fully open: dp/dt = k_FW/(pi^2 r^4) C_d A_v sqrt(2 |dp| / rho) sgn(dp).

    sgn(dp) sqrt(|dp|) is regularised as dp / (dp^2 + p_reg^2)^(1/4), which is smooth at dp = 0.
    """
    dp = p_MC - p_FW
    return K.valve_gain * dp / (dp**2 + K.p_reg**2) ** 0.25


def longitudinal_slip(omega_w, v, K: Constants):
    """kappa = (r omega_w - v) / sqrt(v^2 + v_floor^2)."""
    return (K.r * omega_w - v) / ca.sqrt(v**2 + K.v_floor**2)


def tyre_force(kappa, K: Constants):
    """Pacejka magic formula: F_x = F_z D sin(C atan(B k - E (B k - atan(B k))))."""
    Bk = K.B * kappa
    return K.F_z * K.D * ca.sin(K.C * ca.atan(Bk - K.E * (Bk - ca.atan(Bk))))


def vehicle_acceleration(F_x, v, K: Constants):
    """m dv/dt = n F_x - rho C_d A v^2 / 2 - m g f_r (driven wheels' forces, rear wheels rolling)."""
    drag = 0.5 * K.rho_air * K.C_d * K.A_f * v * ca.fabs(v)
    rolling = K.m * GRAVITY_M_PER_S2 * K.f_r * ca.tanh(v / 0.1)
    return (K.n * F_x - drag - rolling) / K.m
