"""The paper's Figures 3–9 and the field view of a run, each drawn from its columns."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Callable

import numpy as np

from .geometry import (
    VehicleGeometry,
    ideal_path,
    implement_off_tracking_m,
    lateral_offset_m,
    vehicle_geometry,
)
from .style import (
    RAD2DEG,
    STYLE,
    FigureSpec,
    PlotContext,
    error_panel,
    legend_above,
    limit_lines,
    new_figure,
    panel_title,
    plot_series,
    signal_panel,
    suptitle,
)

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec(
        'fig3_steering',
        'Figure 3',
        'Steering angle',
        "(a) The driver's road-wheel angle δ_d (left axis) and the steering-wheel "
        'angle it comes from (right axis, δ_d × steering ratio), with the front '
        'road-wheel angle actually applied, δ_f = δ_d + δ_c; (b) the AFS corrective '
        'angle δ_c. Degrees.',
    ),
    FigureSpec(
        'fig4_lateral_velocity',
        'Figure 4',
        'Tractor lateral velocity',
        '(a) Lateral velocity v_y of the tractor CG (solid) and the ideal-tractor '
        'reference v_y,ref (dashed), m/s; (b) tracking error e_y = v_y − v_y,ref on '
        'its own scale.',
    ),
    FigureSpec(
        'fig5_yaw_rate',
        'Figure 5',
        'Tractor yaw rate',
        '(a) Yaw rate ω_t of the tractor (solid) and the ideal-tractor reference ω_ref '
        '(dashed), deg/s; (b) tracking error e_z = ω_t − ω_ref on its own scale.',
    ),
    FigureSpec(
        'fig6_actuators',
        'Figure 6',
        'AFS and RTV actions',
        '(a) AFS corrective steer angle δ_c (deg); (b) the AFS lateral-force increment '
        'Δ_f the control law asks for (N); (c) RTV yaw moment M_z (N m). Actuator '
        'limits are drawn (dotted) when a signal comes within half of them.',
    ),
    FigureSpec(
        'fig7_implement',
        'Figure 7',
        'Implement yaw rate and hitch angle',
        '(a) Yaw rate ω_i of the implement, with the tractor yaw rate ω_t for '
        'comparison, deg/s; (b) their difference θ̇ = ω_t − ω_i, deg/s; (c) the hitch '
        '(articulation) angle θ = ψ_t − ψ_i, deg.',
    ),
    FigureSpec(
        'fig8_estimator_lateral',
        'Figure 8',
        'Estimator, lateral channel',
        '(a) Tracking error e_y (solid) and its estimate χ₁,y (dashed), m/s; (b) the '
        'true lumped uncertainty δ_y (solid) and its estimate χ₂,y (dashed), m/s²; '
        '(c) error χ₁,y − e_y; (d) error χ₂,y − δ_y, each on its own scale.',
        needs_estimator=True,
    ),
    FigureSpec(
        'fig9_estimator_yaw',
        'Figure 9',
        'Estimator, yaw channel',
        '(a) Tracking error e_z (solid) and its estimate χ₁,z (dashed), deg/s; (b) the '
        'true lumped uncertainty δ_z (solid) and its estimate χ₂,z (dashed), deg/s²; '
        '(c) error χ₁,z − e_z; (d) error χ₂,z − δ_z, each on its own scale.',
        needs_estimator=True,
    ),
    FigureSpec(
        'field_view',
        'Field view',
        'Tractor and implement paths',
        '(a) Paths in the field frame (equal scale, m): tractor CG (solid), the ideal '
        "tractor's CG integrated from v_y,ref and ω_ref from the same start (dashed), "
        'and the implement axle, placed from the tractor pose, the hitch angle θ and '
        'the lengths l_p, l_f,i, l_r,i. Outlines at round times show the tractor (front '
        'to rear axle, with an arrow along its heading), the hitch point and the '
        'implement on its drawbar; their widths are for illustration only. (b) '
        "Off-tracking: the implement axle's lateral offset from the tractor CG's path "
        "(positive to the left, i.e. inside a left turn); (c) the tractor CG's lateral "
        "offset from the ideal tractor's path, the tracking error seen on the ground.",
    ),
)


# --- the figures -------------------------------------------------------------------------------

# Mathtext symbols of the paper's notation, shared by labels and legends.
SYM = {
    'v_y': r'$v_y$',
    'v_y_ref': r'$v_{y,\mathrm{ref}}$',
    'e_y': r'$e_y$',
    'w_t': r'$\omega_t$',
    'w_ref': r'$\omega_\mathrm{ref}$',
    'e_z': r'$e_z$',
    'w_i': r'$\omega_i$',
    'theta': r'$\theta$',
    'theta_dot': r'$\dot{\theta}$',
    'd_d': r'$\delta_d$',
    'd_c': r'$\delta_c$',
    'd_f': r'$\delta_f$',
    'D_f': r'$\Delta_f$',
    'M_z': r'$M_z$',
}


def _steering_ratio(ctx: PlotContext) -> float | None:
    if ctx.cfg is not None:
        return ctx.cfg.maneuver.steering_ratio
    d, sw = ctx.cols['delta_d_rad'], ctx.cols['steer_wheel_rad']
    moving = np.abs(d) > 1e-9
    return float(np.median(sw[moving] / d[moving])) if np.any(moving) else None


def fig_steering(ctx: PlotContext, spec: FigureSpec) -> Figure:
    """Figure 3: driver's road-wheel angle (steering wheel on a second axis) and AFS angle."""
    c, t = ctx.cols, ctx.t
    fig, axes = new_figure(ctx, spec, 2, height_ratios=(3, 2))
    ax = axes[0, 0]
    panel_title(ax, 'a', 'Road-wheel angle')
    plot_series(ax, t, c['delta_d_rad'] * RAD2DEG, 'actual', f'driver {SYM["d_d"]}')
    plot_series(
        ax,
        t,
        (c['delta_d_rad'] + c['delta_c_rad']) * RAD2DEG,
        'applied',
        r'applied $\delta_f = \delta_d + \delta_c$',
    )
    ax.set_ylabel('road-wheel angle (deg)')
    legend_above(ax)
    ratio = _steering_ratio(ctx)
    if ratio:
        sec = ax.secondary_yaxis('right', functions=(lambda a: a * ratio, lambda a: a / ratio))
        sec.set_ylabel(f'steering-wheel angle (deg)\n= {ratio:g} × road-wheel angle')
    ax = axes[1, 0]
    panel_title(ax, 'b', 'AFS corrective angle')
    ax.axhline(0.0, color='0.4', linewidth=0.8)
    values = c['delta_c_rad'] * RAD2DEG
    factor = signal_panel(ax, t, [(values, 'actual', SYM['d_c'])], SYM['d_c'], 'deg')
    if ctx.cfg is not None:
        limit_lines(
            ax, values, ctx.cfg.controller.limits.afs_angle_max_deg, factor, 'actuator limit'
        )
    return fig


def _tracking_figure(
    ctx: PlotContext,
    spec: FigureSpec,
    actual: np.ndarray,
    ref: np.ndarray,
    names: tuple[str, str, str],
    unit: str,
    what: str,
) -> Figure:
    sym, ref_sym, err_sym = (SYM[n] for n in names)
    fig, axes = new_figure(ctx, spec, 2, height_ratios=(3, 2))
    panel_title(axes[0, 0], 'a', f'{what} and its reference')
    signal_panel(
        axes[0, 0],
        ctx.t,
        [(actual, 'actual', f'tractor {sym}'), (ref, 'reference', f'ideal tractor {ref_sym}')],
        sym,
        unit,
    )
    panel_title(axes[1, 0], 'b', 'Tracking error')
    eq = f'{err_sym[:-1]} = {sym[1:-1]} - {ref_sym[1:]}'
    error_panel(axes[1, 0], ctx.t, actual - ref, err_sym, unit, eq)
    return fig


def fig_lateral_velocity(ctx: PlotContext, spec: FigureSpec) -> Figure:
    """Figure 4: lateral velocity, reference and tracking error (m/s)."""
    c = ctx.cols
    return _tracking_figure(
        ctx,
        spec,
        c['v_y_mps'],
        c['v_y_ref_mps'],
        ('v_y', 'v_y_ref', 'e_y'),
        'm/s',
        'Lateral velocity',
    )


def fig_yaw_rate(ctx: PlotContext, spec: FigureSpec) -> Figure:
    """Figure 5: yaw rate, reference and tracking error (deg/s)."""
    c = ctx.cols
    return _tracking_figure(
        ctx,
        spec,
        c['yaw_rate_rps'] * RAD2DEG,
        c['yaw_rate_ref_rps'] * RAD2DEG,
        ('w_t', 'w_ref', 'e_z'),
        'deg/s',
        'Yaw rate',
    )


def fig_actuators(ctx: PlotContext, spec: FigureSpec) -> Figure:
    """Figure 6: AFS angle (deg) and force (N), RTV yaw moment (N m)."""
    c, t = ctx.cols, ctx.t
    fig, axes = new_figure(ctx, spec, 3)
    lim = ctx.cfg.controller.limits if ctx.cfg is not None else None
    panels = (
        (
            'a',
            'AFS corrective steer angle',
            c['delta_c_rad'] * RAD2DEG,
            'd_c',
            'deg',
            lim.afs_angle_max_deg if lim else None,
        ),
        ('b', 'AFS lateral-force increment', c['afs_force_n'], 'D_f', 'N', None),
        (
            'c',
            'RTV yaw moment',
            c['yaw_moment_nm'],
            'M_z',
            'N m',
            lim.yaw_moment_max_nm if lim else None,
        ),
    )
    for ax, (letter, title, values, name, unit, limit) in zip(axes[:, 0], panels):
        panel_title(ax, letter, title)
        ax.axhline(0.0, color='0.4', linewidth=0.8)
        factor = signal_panel(ax, t, [(values, 'actual', SYM[name])], SYM[name], unit)
        if limit is not None:
            limit_lines(ax, values, limit, factor, 'actuator limit')
    return fig


def fig_implement(ctx: PlotContext, spec: FigureSpec) -> Figure:
    """Figure 7: implement yaw rate, yaw-rate difference and hitch angle (deg/s, deg)."""
    c, t = ctx.cols, ctx.t
    w_t, w_i = c['yaw_rate_rps'] * RAD2DEG, c['implement_yaw_rate_rps'] * RAD2DEG
    fig, axes = new_figure(ctx, spec, 3)
    panel_title(axes[0, 0], 'a', 'Implement yaw rate')
    signal_panel(
        axes[0, 0],
        t,
        [(w_t, 'context', f'tractor {SYM["w_t"]}'), (w_i, 'actual', f'implement {SYM["w_i"]}')],
        'yaw rate',
        'deg/s',
    )
    panel_title(axes[1, 0], 'b', 'Yaw-rate difference (hitch-angle rate)')
    error_panel(
        axes[1, 0], t, w_t - w_i, SYM['theta_dot'], 'deg/s', r'$\dot{\theta} = \omega_t - \omega_i$'
    )
    panel_title(axes[2, 0], 'c', 'Hitch angle')
    axes[2, 0].axhline(0.0, color='0.4', linewidth=0.8)
    signal_panel(
        axes[2, 0],
        t,
        [(c['hitch_angle_rad'] * RAD2DEG, 'actual', r'$\theta = \psi_t - \psi_i$')],
        SYM['theta'],
        'deg',
    )
    return fig


def _estimator_figure(
    ctx: PlotContext, spec: FigureSpec, ch: str, scale: float, e_unit: str, d_unit: str
) -> Figure:
    c, t = ctx.cols, ctx.t
    if ch == 'y':
        e = c['v_y_mps'] - c['v_y_ref_mps']
    else:
        e = c['yaw_rate_rps'] - c['yaw_rate_ref_rps']
    e, chi1 = e * scale, c[f'chi1_{ch}'] * scale
    delta, chi2 = c[f'delta_{ch}_true'] * scale, c[f'chi2_{ch}'] * scale
    s_e, s_d = f'e_{ch}', rf'\delta_{ch}'
    s_1, s_2 = rf'\chi_{{1,{ch}}}', rf'\chi_{{2,{ch}}}'
    fig, axes = new_figure(ctx, spec, 2, 2, panel_height_in=2.8)
    panel_title(axes[0, 0], 'a', r'Tracking error and $\chi_1$')
    signal_panel(
        axes[0, 0],
        t,
        [(e, 'actual', f'${s_e}$'), (chi1, 'estimate', f'${s_1}$')],
        f'${s_e}$, ${s_1}$',
        e_unit,
    )
    panel_title(axes[0, 1], 'b', r'Lumped uncertainty and $\chi_2$')
    signal_panel(
        axes[0, 1],
        t,
        [(delta, 'actual', f'true ${s_d}$'), (chi2, 'estimate', f'${s_2}$')],
        f'${s_d}$, ${s_2}$',
        d_unit,
    )
    panel_title(axes[1, 0], 'c', r'Error of $\chi_1$')
    error_panel(axes[1, 0], t, chi1 - e, f'${s_1} - {s_e}$', e_unit, f'${s_1} - {s_e}$')
    panel_title(axes[1, 1], 'd', r'Error of $\chi_2$')
    error_panel(axes[1, 1], t, chi2 - delta, f'${s_2} - {s_d}$', d_unit, f'${s_2} - {s_d}$')
    return fig


def fig_estimator_lateral(ctx: PlotContext, spec: FigureSpec) -> Figure:
    """Figure 8: estimator outputs of the lateral channel against e_y and the true δ_y."""
    return _estimator_figure(ctx, spec, 'y', 1.0, 'm/s', 'm/s²')


def fig_estimator_yaw(ctx: PlotContext, spec: FigureSpec) -> Figure:
    """Figure 9: estimator outputs of the yaw channel against e_z and the true δ_z (deg)."""
    return _estimator_figure(ctx, spec, 'z', RAD2DEG, 'deg/s', 'deg/s²')


# Outline sizes for the drawing only: the single-track model has no widths.
TRACTOR_WIDTH_M = 2.2
TRACTOR_OVERHANG_M = 0.6
IMPLEMENT_WIDTH_M = 2.6
IMPLEMENT_LENGTH_M = 1.6


def _outline_times(t0: float, t1: float, most: int = 8, min_step_s: float = 0.0) -> list[float]:
    """Round times (multiples of 1, 2, 5, 10, ... s) in ``[t0, t1]``: at most ``most``, at
    least ``min_step_s`` apart."""
    for step in (1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0):
        if step < min_step_s:
            continue
        first = math.ceil(t0 / step) * step
        times = [float(x) for x in np.arange(first, t1 + 1e-9, step)]
        if len(times) <= most:
            return times
    return [t0, t1]


def _rectangle(
    centre: np.ndarray, heading: float, front_m: float, back_m: float, width_m: float
) -> np.ndarray:
    u = np.array([math.cos(heading), math.sin(heading)])
    n = np.array([-u[1], u[0]])
    h = 0.5 * width_m
    return np.array(
        [
            centre + front_m * u + h * n,
            centre + front_m * u - h * n,
            centre - back_m * u - h * n,
            centre - back_m * u + h * n,
        ]
    )


def _draw_outlines(ax: Axes, ctx: PlotContext, geo: VehicleGeometry) -> None:
    from matplotlib.patches import Polygon

    assert ctx.cfg is not None
    v, t = ctx.cfg.vehicle, ctx.t
    colour = STYLE['implement']['color']
    # Outlines at least 1.5 vehicle-combination lengths apart, so they do not touch.
    length_m = (
        v.l_f_t_m + v.l_p_m + v.l_f_i_m + v.l_r_i_m + TRACTOR_OVERHANG_M + 0.5 * IMPLEMENT_LENGTH_M
    )
    min_step_s = 1.5 * length_m / ctx.v_x_mps
    times = _outline_times(float(t[0]), float(t[-1]), min_step_s=min_step_s)
    if float(t[-1]) - times[-1] >= min_step_s:
        times.append(float(t[-1]))  # the final pose, when it does not touch the last outline
    for ts in times:
        k = int(np.argmin(np.abs(t - ts)))
        psi, psi_i = float(geo.heading_rad[k]), float(geo.implement_heading_rad[k])
        u = np.array([math.cos(psi), math.sin(psi)])
        body = _rectangle(
            geo.cg[k],
            psi,
            v.l_f_t_m + TRACTOR_OVERHANG_M,
            v.l_r_t_m + TRACTOR_OVERHANG_M,
            TRACTOR_WIDTH_M,
        )
        ax.add_patch(
            Polygon(
                body,
                closed=True,
                facecolor='0.3',
                alpha=0.22,
                edgecolor='black',
                linewidth=1.0,
                zorder=3,
            )
        )
        ax.annotate(
            '',
            xy=tuple(geo.front_axle[k] + 1.4 * u),
            xytext=tuple(geo.rear_axle[k]),
            zorder=4,
            arrowprops={
                'arrowstyle': '-|>',
                'color': 'black',
                'linewidth': 1.0,
                'shrinkA': 0,
                'shrinkB': 0,
            },
        )
        imp = _rectangle(
            geo.implement_axle[k],
            psi_i,
            0.5 * IMPLEMENT_LENGTH_M,
            0.5 * IMPLEMENT_LENGTH_M,
            IMPLEMENT_WIDTH_M,
        )
        ax.add_patch(
            Polygon(
                imp,
                closed=True,
                facecolor=colour,
                alpha=0.28,
                edgecolor=colour,
                linewidth=1.0,
                zorder=3,
            )
        )
        ax.plot(
            [geo.hitch[k, 0], geo.implement_axle[k, 0]],
            [geo.hitch[k, 1], geo.implement_axle[k, 1]],
            color=colour,
            linewidth=1.6,
            zorder=4,
        )
        ax.plot(
            [geo.hitch[k, 0]],
            [geo.hitch[k, 1]],
            marker='o',
            markersize=3.5,
            color='black',
            zorder=5,
        )
        normal = np.array([-u[1], u[0]])
        ax.annotate(
            f't = {ts:.3g} s',
            xy=tuple(geo.cg[k] + 3.2 * normal),
            ha='center',
            va='center',
            fontsize=9,
            color='0.25',
            zorder=5,
        )


def fig_field_view(ctx: PlotContext, spec: FigureSpec) -> Figure:
    """Field view: paths with outlines (m, equal scale) and the offsets between them."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    c, t = ctx.cols, ctx.t
    cg = np.column_stack([c['x_m'], c['y_m']])
    ideal = ideal_path(c, ctx.v_x_mps)
    geo = vehicle_geometry(c, ctx.cfg) if ctx.cfg is not None else None
    pts = np.vstack([cg, ideal] + ([geo.implement_axle, geo.front_axle] if geo is not None else []))
    margin_m = 6.0
    span = np.ptp(pts, axis=0) + 2.0 * margin_m
    # Axes about 11.2 in wide; 0.8 in for the panel title and the axis label.
    map_height_in = float(np.clip(11.2 * span[1] / span[0], 1.6, 5.5)) + 0.8
    offsets = [
        (
            "Tractor CG: lateral offset from the ideal tractor's path",
            'actual',
            'tractor CG',
            lateral_offset_m(ideal, cg),
        )
    ]
    if geo is not None and ctx.cfg is not None:
        offsets.insert(
            0,
            (
                "Implement off-tracking: lateral offset of its axle from the tractor CG's path",
                'implement',
                'implement axle',
                implement_off_tracking_m(c, ctx.cfg, geo),
            ),
        )
    fig = Figure(figsize=(12.0, 1.2 + map_height_in + 2.0 * len(offsets)), layout='constrained')
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(
        1 + len(offsets), 1, height_ratios=[map_height_in] + [2.0] * len(offsets)
    )
    fig.suptitle(suptitle(ctx, spec))
    ax = fig.add_subplot(grid[0])
    ax.plot(cg[:, 0], cg[:, 1], label='tractor CG', zorder=2, **STYLE['actual'])
    ax.plot(ideal[:, 0], ideal[:, 1], label='ideal tractor CG', zorder=2.2, **STYLE['reference'])
    if geo is not None:
        ax.plot(
            geo.implement_axle[:, 0],
            geo.implement_axle[:, 1],
            label='implement axle',
            zorder=1.8,
            **STYLE['implement'],
        )
        _draw_outlines(ax, ctx, geo)
    else:
        ax.text(
            0.01,
            0.03,
            'implement not drawn: the run carries no configuration (vehicle lengths unknown)',
            transform=ax.transAxes,
            fontsize=9,
            color='0.3',
        )
    lo, hi = pts.min(axis=0) - margin_m, pts.max(axis=0) + margin_m
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect('equal', adjustable='box')
    ax.set_xlabel('field X (m)')
    ax.set_ylabel('field Y (m)')
    panel_title(ax, 'a', 'Paths (X forward at the start, Y to the left)')
    legend_above(ax)
    first = None
    for i, (title, role, label, off) in enumerate(offsets):
        sub = fig.add_subplot(grid[1 + i], sharex=first)
        first = first or sub
        sub.set_xlim(float(t[0]), float(t[-1]))
        for e in ctx.events_s:
            sub.axvline(e, color='0.75', linewidth=0.8, linestyle=':', zorder=0)
        panel_title(sub, chr(ord('b') + i), f'{title} (positive to the left)')
        sub.axhline(0.0, color='0.4', linewidth=0.8)
        signal_panel(sub, t, [(off, role, label)], 'offset', 'm')
    for sub in fig.axes[1:-1]:
        sub.tick_params(labelbottom=False)
    fig.axes[-1].set_xlabel('time t (s)')
    return fig


DRAW: dict[str, Callable[[PlotContext, FigureSpec], Figure]] = {
    'fig3_steering': fig_steering,
    'fig4_lateral_velocity': fig_lateral_velocity,
    'fig5_yaw_rate': fig_yaw_rate,
    'fig6_actuators': fig_actuators,
    'fig7_implement': fig_implement,
    'fig8_estimator_lateral': fig_estimator_lateral,
    'fig9_estimator_yaw': fig_estimator_yaw,
    'field_view': fig_field_view,
}
