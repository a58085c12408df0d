"""The closed loop's tick as kernels: one function per stage, chained by :func:`tick` in the
order of :meth:`.tick.ClosedLoop.tick`; :func:`advance` runs a block of ticks of one vehicle,
:func:`advance_batch` the same function over ``N`` vehicles in parallel."""

from __future__ import annotations

import math

import numpy as np

from ._jit import decorators
from .control import cancelling_request, limit, sampled_request, super_twisting
from .layout import (
    A_LATE,
    A_LATE_ROWS,
    A_PEAKS,
    A_ROWS,
    A_SAT,
    A_SUMS,
    C_AY,
    C_HITCH,
    C_IMPL_VY,
    C_IMPL_YAW,
    C_ROAD,
    C_VX,
    C_VY,
    C_YAW,
    L_FORCE_FORM,
    L_IMPLICIT,
    L_L1Y,
    L_L1Z,
    L_L2Y,
    L_L2Z,
    L_MODE,
    MODE_HOSM,
    MODE_NONE,
    MODE_SAMPLED,
    N_COLUMNS,
    O_ANGLE,
    O_FORCE,
    O_MOMENT,
    OUTPUT_ROWS,
    P_G,
    P_LF,
    P_LFI,
    P_LP,
    S_AFS_CMD,
    S_CHI,
    S_DC,
    S_DD_END,
    S_EST_SET,
    S_I,
    S_LAST_DD,
    S_LAST_DD_SET,
    S_MZ,
    S_NU,
    S_PREV,
    S_R,
    S_RT,
    S_SAMPLED,
    S_SAMPLED_SET,
    S_VF,
    S_VF_SET,
    S_VX_PREV,
    S_VX_PREV_SET,
    S_X,
    U_EXACT_REF,
    U_FIRST_ORDER,
    U_H,
    U_MAX_HITCH,
    U_MAX_V_Y,
    U_MAX_YAW_RATE,
    U_NSUB,
    U_SENSORS_IDEAL,
    U_SPEED_A,
    U_T_SETTLE,
)
from .physics import plant_accelerations, plant_step, reference_derivative, reference_step
from .sensing import actuate, measure

kernel, parallel_kernel, prange = decorators(__name__)

NAN = math.nan


@kernel
def sense(s, true_p, nom, run, t, dd, v_x, ground, sens):
    """The truth of every measured channel at this tick (the inputs applied just before) and
    what the tractor measures: ``(a_y, (δ_d, v_x, v_y, ω_t, a_y, ω_i, θ) measured)``."""
    sp, ss, sh, sd = sens[0], sens[1], sens[2], sens[3]
    gs, down, mu = ground[0], ground[1], ground[2]
    x0, x1, x2, x3, x4 = s[S_X], s[S_X + 1], s[S_X + 2], s[S_X + 3], s[S_X + 4]
    dc, force, mz = s[S_PREV], s[S_PREV + 1], s[S_PREV + 2]
    a = plant_accelerations(
        true_p, x0, x1, x2, x3, s[S_DD_END] + dc, force, mz, v_x, mu, gs, x4, down
    )
    a_y = a[0] + v_x * x1
    if gs != 0.0:
        a_y = a_y - gs * math.sin(down - x4)
    if run[U_SENSORS_IDEAL] != 0.0:  # the paper's world: every channel exact
        return a_y, (dd, v_x, x0, x1, a_y, x2, x3)
    impl_vy = x0 - nom[P_LP] * x1 - nom[P_LFI] * x2 + v_x * x3
    measure(sp, ss, sh, sd, C_IMPL_VY, t, impl_vy)
    return a_y, (
        measure(sp, ss, sh, sd, C_ROAD, t, dd),
        measure(sp, ss, sh, sd, C_VX, t, v_x),
        measure(sp, ss, sh, sd, C_VY, t, x0),
        measure(sp, ss, sh, sd, C_YAW, t, x1),
        measure(sp, ss, sh, sd, C_AY, t, a_y),
        measure(sp, ss, sh, sd, C_IMPL_YAW, t, x2),
        measure(sp, ss, sh, sd, C_HITCH, t, x3),
    )


@kernel
def follow_reference(s, q, run, dd, v_x, field):
    """The controller's reference (:meth:`.tick.ReferenceStage.follow`): advanced from the
    last measured driver angle to ``dd`` at the speed measured at the last tick (filtered),
    then ``(r, ṙ)``."""
    v_ref = v_x if s[S_VX_PREV_SET] == 0.0 else s[S_VX_PREV]
    s[S_VX_PREV], s[S_VX_PREV_SET] = v_x, 1.0
    a = run[U_SPEED_A]
    if s[S_VF_SET] == 0.0 or a == 1.0:
        s[S_VF] = v_ref
    else:
        s[S_VF] = s[S_VF] + a * (v_ref - s[S_VF])
    s[S_VF_SET] = 1.0
    if s[S_LAST_DD_SET] != 0.0:
        h, last = run[U_H], s[S_LAST_DD]
        slope = (dd - last) / h if run[U_FIRST_ORDER] != 0.0 else 0.0
        s[S_R], s[S_R + 1] = reference_step(
            q, s[S_R], s[S_R + 1], h, int(run[U_NSUB]), last, slope, s[S_VF], field, 0
        )
    s[S_LAST_DD], s[S_LAST_DD_SET] = dd, 1.0
    rd0, rd1 = reference_derivative(q, s[S_R], s[S_R + 1], dd, s[S_VF])
    return s[S_R], s[S_R + 1], rd0, rd1


@kernel
def estimate(s, law, run, e_y, e_z):
    """The super-twisting estimator (``hosm``): the first tick initialises at the measured
    errors, the next ones advance with ``ν`` of the last tick; ``(χ₁,y, χ₂,y, χ₁,z, χ₂,z)``."""
    if int(law[L_MODE]) == MODE_HOSM:
        if s[S_EST_SET] == 0.0:
            s[S_CHI], s[S_CHI + 1], s[S_CHI + 2], s[S_CHI + 3] = e_y, 0.0, e_z, 0.0
            s[S_EST_SET] = 1.0
        else:
            h, imp = run[U_H], law[L_IMPLICIT] != 0.0
            s[S_CHI], s[S_CHI + 1] = super_twisting(
                s[S_CHI], s[S_CHI + 1], e_y, s[S_NU], h, law[L_L1Y], law[L_L2Y], imp
            )
            s[S_CHI + 2], s[S_CHI + 3] = super_twisting(
                s[S_CHI + 2], s[S_CHI + 3], e_z, s[S_NU + 1], h, law[L_L1Z], law[L_L2Z], imp
            )
    return s[S_CHI], s[S_CHI + 1], s[S_CHI + 2], s[S_CHI + 3]


@kernel
def command(s, nom, q, law, run, m, r0, r1, rd0, rd1, chi2_y, chi2_z, field, out):
    """The law's commands (:meth:`.control.Controller.compute`) at the measured
    ``m = (δ_d, v_x, v_y, ω_t, a_y, ω_i, θ)``: ``(δ_c, Δ_f, M_z, saturated, φ_y, φ_z,
    (G u)_y, (G u)_z)``; updates the integrators, the limiter and the sampled law's memory
    and ``ν`` for the estimator's next update."""
    m_dd, m_vx, m_vy, m_wt, m_wi, m_th = m[0], m[1], m[2], m[3], m[5], m[6]
    h = run[U_H]
    mode = int(law[L_MODE])
    force_form = law[L_FORCE_FORM] != 0.0
    e_y, e_z = m_vy - r0, m_wt - r1
    phi_y, phi_z, _ = plant_accelerations(
        nom, m_vy, m_wt, m_wi, m_th, m_dd, 0.0, 0.0, m_vx, 1.0, 0.0, 0.0, 0.0
    )
    if mode == MODE_NONE:
        force_des, mz_des = 0.0, 0.0
    elif mode == MODE_SAMPLED:
        force_des, mz_des = sampled_request(
            s, nom, q, law, run, (m_vy, m_wt, m_wi, m_th), m_vx, m_dd, r0, r1, e_y, e_z, field, out
        )
    else:
        c2y, c2z = (chi2_y, chi2_z) if mode == MODE_HOSM else (0.0, 0.0)
        force_des, mz_des = cancelling_request(
            law, nom, e_y, e_z, s[S_I], s[S_I + 1], rd0, rd1, c2y, c2z, phi_y, phi_z
        )
    alpha_d = m_dd - (m_vy + nom[P_LF] * m_wt) / m_vx
    delta_c, force, mz, saturated = limit(
        law, alpha_d, force_des, mz_des, s[S_DC], s[S_MZ], mode == MODE_SAMPLED and not force_form
    )
    s[S_DC], s[S_MZ] = delta_c, mz
    s[S_AFS_CMD] = force if force_form else delta_c
    if mode != MODE_NONE and not saturated:
        s[S_I] = s[S_I] + h * e_y
        s[S_I + 1] = s[S_I + 1] + h * e_z
    if mode == MODE_SAMPLED:
        o = S_SAMPLED
        s[o], s[o + 1], s[o + 2], s[o + 3], s[o + 4] = m_vy, m_wt, m_wi, m_th, m_vx
        s[o + 5], s[o + 6], s[o + 7] = m_dd, s[S_AFS_CMD], mz
        s[S_SAMPLED_SET] = 1.0
    g = P_G
    gu_y = nom[g] * force + nom[g + 1] * mz
    gu_z = nom[g + 2] * force + nom[g + 3] * mz
    s[S_NU], s[S_NU + 1] = phi_y + gu_y - rd0, phi_z + gu_z - rd1
    return delta_c, force, mz, saturated, phi_y, phi_z, gu_y, gu_z


@kernel
def actuators(law, run, sens, delta_c, force, mz, out):
    """What the actuators apply in each substep of the coming period (:meth:`.tick.
    PlantStage.actuate`) into ``out``; the force form's ``Δ_f`` passes unchanged."""
    n = int(run[U_NSUB])
    ap, ast, al = sens[4], sens[5], sens[6]
    if law[L_FORCE_FORM] != 0.0:
        for i in range(n):
            out[O_FORCE, i], out[O_ANGLE, i] = force, 0.0
    else:
        actuate(ap, ast, al, 0, delta_c, out, O_ANGLE, n)
        for i in range(n):
            out[O_FORCE, i] = 0.0
    actuate(ap, ast, al, 1, mz, out, O_MOMENT, n)


@kernel
def ground_truth(s, true_p, nom, run, dd, v_x, ground, out, phi_y, phi_z, gu_y, gu_z):
    """``δ``: the true ``(v̇_y, ω̇_t)`` with the first substep's applied inputs, minus the
    nominal ``φ(x) + G u`` (:meth:`.tick.PlantStage.ground_truth`; ``φ`` at the true state
    unless the sensors are exact and the law's is that)."""
    x0, x1, x2, x3 = s[S_X], s[S_X + 1], s[S_X + 2], s[S_X + 3]
    if run[U_SENSORS_IDEAL] == 0.0:
        phi_y, phi_z, _ = plant_accelerations(
            nom, x0, x1, x2, x3, dd, 0.0, 0.0, v_x, 1.0, 0.0, 0.0, 0.0
        )
    a = plant_accelerations(
        true_p,
        x0,
        x1,
        x2,
        x3,
        dd + out[O_ANGLE, 0],
        out[O_FORCE, 0],
        out[O_MOMENT, 0],
        v_x,
        ground[2],
        ground[0],
        s[S_X + 4],
        ground[1],
    )
    return a[0] - phi_y - gu_y, a[1] - phi_z - gu_z


@kernel
def advance_plant(s, true_p, q, run, dd, dd_next, field, j, out):
    """The coming period: the ideal tractor of the true inputs (unless it is the
    controller's reference), then the plant with the actuators' outputs."""
    h, n = run[U_H], int(run[U_NSUB])
    slope = (dd_next - dd) / h
    if run[U_EXACT_REF] == 0.0:
        s[S_RT], s[S_RT + 1] = reference_step(
            q, s[S_RT], s[S_RT + 1], h, n, dd, slope, NAN, field, j
        )
    x = (s[S_X], s[S_X + 1], s[S_X + 2], s[S_X + 3], s[S_X + 4], s[S_X + 5], s[S_X + 6])
    x = plant_step(true_p, x, h, n, dd, slope, field, j, out)
    for i in range(7):
        s[S_X + i] = x[i]
    s[S_PREV], s[S_PREV + 1], s[S_PREV + 2] = (
        out[O_ANGLE, n - 1],
        out[O_FORCE, n - 1],
        out[O_MOMENT, n - 1],
    )
    s[S_DD_END] = dd_next


@kernel
def tick(
    s,
    true_p,
    nom,
    q,
    law,
    run,
    t,
    steer_wheel,
    dd,
    dd_next,
    v_x,
    ground,
    field,
    j,
    sens,
    row,
    out,
    pfield,
    pout,
):
    """One control tick of one vehicle (:meth:`.tick.ClosedLoop.tick`): reads and updates
    the state ``s`` and the memories in ``sens`` (sensor parameters, states, histories,
    random draws; actuator parameters, states, dead-time lines), fills ``row`` (the columns
    of :data:`.simulate.COLUMNS`); returns whether a limit was active.

    ``dd``, ``dd_next``: the driver's true angle now and at the next tick; ``v_x``,
    ``ground`` (``g sin φ``, downhill heading, friction factor, ``φ``): the field now;
    ``field[j]``: speed and ground per plant substep of the coming period. ``out``,
    ``pfield``, ``pout``: scratch (:func:`advance`)."""
    a_y, m = sense(s, true_p, nom, run, t, dd, v_x, ground, sens)
    r0, r1, rd0, rd1 = follow_reference(s, q, run, m[0], m[1], pfield)
    chi1_y, chi2_y, chi1_z, chi2_z = estimate(s, law, run, m[2] - r0, m[3] - r1)
    delta_c, force, mz, saturated, phi_y, phi_z, gu_y, gu_z = command(
        s, nom, q, law, run, m, r0, r1, rd0, rd1, chi2_y, chi2_z, pfield, pout
    )
    actuators(law, run, sens, delta_c, force, mz, out)
    delta_y, delta_z = ground_truth(
        s, true_p, nom, run, dd, v_x, ground, out, phi_y, phi_z, gu_y, gu_z
    )
    rt0, rt1 = (r0, r1) if run[U_EXACT_REF] != 0.0 else (s[S_RT], s[S_RT + 1])
    x = s[S_X : S_X + 7]
    values = (
        t,
        steer_wheel,
        dd,
        delta_c,
        x[0],
        x[1],
        x[2],
        x[3],
        r0,
        r1,
        force,
        mz,
        chi1_y,
        chi2_y,
        chi1_z,
        chi2_z,
        delta_y,
        delta_z,
        x[5],
        x[6],
        x[4],
        v_x,
        m[1],
        m[2],
        m[3],
        m[5],
        m[6],
        m[0],
        m[4],
        out[O_ANGLE, 0],
        out[O_MOMENT, 0],
        ground[3],
        ground[2],
        a_y,
        rt0,
        rt1,
        m[2],
        m[2] - x[0],
    )
    for i in range(N_COLUMNS):
        row[i] = values[i]
    advance_plant(s, true_p, q, run, dd, dd_next, field, j, out)
    return saturated


@kernel
def invalid_row(row, run):
    """Whether a row is outside the model's validity (:func:`.simulate.invalid`; the bounds
    are the run's)."""
    total = 0.0
    for j in range(row.shape[0]):
        total += row[j]
    if not math.isfinite(total):
        return True
    w = run[U_MAX_YAW_RATE]
    return (
        abs(row[4]) > run[U_MAX_V_Y]
        or abs(row[5]) > w
        or abs(row[6]) > w
        or abs(row[7]) > run[U_MAX_HITCH]
    )


@kernel
def accumulate(acc, row, late_from):
    """Add one row to the metric sums (:class:`.metrics.MetricAccumulator`: the true
    tracking errors against the ideal tractor of the true inputs, the commands, the hitch,
    ``δ`` and ``χ₂ − δ`` after ``late_from``)."""
    e_y, e_z = row[4] - row[34], row[5] - row[35]
    acc[A_SUMS] += e_y * e_y
    acc[A_SUMS + 1] += e_z * e_z
    acc[A_SUMS + 2] += row[3] * row[3]
    acc[A_SUMS + 3] += row[11] * row[11]
    k = A_PEAKS
    for j, v in enumerate((e_y, e_z, row[3], row[10], row[11], row[7])):
        a = abs(v)
        if a > acc[k + j] or acc[k + j] != acc[k + j]:
            acc[k + j] = a
    acc[A_ROWS] += 1.0
    if row[0] >= late_from:
        d_y, d_z = row[16], row[17]
        c_y, c_z = row[13] - d_y, row[15] - d_z
        acc[A_LATE] += d_y * d_y
        acc[A_LATE + 1] += d_z * d_z
        acc[A_LATE + 2] += c_y * c_y
        acc[A_LATE + 3] += c_z * c_z
        acc[A_LATE_ROWS] += 1.0


@kernel
def advance(s, true_p, nom, q, law, run, t, steer, road, v_x, ground, field, sens, rows, keep, acc):
    """The ticks of a block of one vehicle (the inputs: one entry per tick; ``steer``,
    ``road``: one more). Fills ``rows`` (when ``keep``) and ``acc``; returns the number of
    valid ticks (the row of the first invalid one is left in ``rows[done]``, or ``rows[0]``
    when not ``keep``)."""
    n_sub = int(run[U_NSUB])
    out = np.zeros((OUTPUT_ROWS, n_sub))
    pout = np.zeros((OUTPUT_ROWS, n_sub))
    pfield = np.zeros((1, 4, n_sub))
    row = np.empty(N_COLUMNS)
    first_order = run[U_FIRST_ORDER] != 0.0
    late = run[U_T_SETTLE]
    ticks = t.shape[0]
    for j in range(ticks):
        dd = road[j]
        dd_next = road[j + 1] if first_order else dd
        target = rows[j] if keep else row
        sat = tick(
            s,
            true_p,
            nom,
            q,
            law,
            run,
            t[j],
            steer[j],
            dd,
            dd_next,
            v_x[j],
            ground[j],
            field,
            j,
            sens,
            target,
            out,
            pfield,
            pout,
        )
        if invalid_row(target, run):
            if not keep:
                rows[0, :] = target
            return j
        accumulate(acc, target, late)
        if sat:
            acc[A_SAT] += 1.0
    return ticks


@parallel_kernel
def advance_batch(
    states,
    plants,
    nom,
    q,
    law,
    run,
    t,
    steer,
    road,
    v_x,
    ground,
    field,
    sens,
    rows,
    keep,
    accs,
    alive,
    died,
    k0,
    bad,
):
    """:func:`advance` for ``N`` vehicles in parallel (``states``, ``plants``, ``accs`` and
    the sensors' and actuators' memories: one entry per vehicle; ``rows``: ``(N, ticks, 38)``
    when ``keep``, else ``(N, 1, 38)``). A vehicle that turns invalid stops: ``died`` gets
    its tick (from ``k0``), ``bad`` its invalid row, and its kept rows stay NaN from that
    tick on."""
    sp, ss, sh, sd, ap, ast, al = sens
    ticks = t.shape[0]
    for i in prange(states.shape[0]):
        if alive[i]:
            done = advance(
                states[i],
                plants[i],
                nom,
                q,
                law,
                run,
                t,
                steer,
                road,
                v_x,
                ground,
                field,
                (sp, ss[i], sh[i], sd[i], ap, ast[i], al[i]),
                rows[i],
                keep,
                accs[i],
            )
            if done < ticks:
                alive[i] = False
                died[i] = k0 + done
                at = done if keep else 0
                bad[i, :] = rows[i, at, :]
                rows[i, at, :] = np.nan
