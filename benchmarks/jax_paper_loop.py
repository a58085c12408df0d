"""The paper's closed loop as a JAX prototype (``jax.lax.scan`` over the ticks, float64), to
choose the compiler of the kernels by measurement: compile time and loop time against numba.

The same stages as benchmarks/paper_loop.c (exact sensors and actuators, constant speed, flat
ground, angle form). Input: the ``.npz`` of constants that ``bench_engines.py --dump`` writes
from the package's records; run it with a Python that has ``jax`` installed::

    python benchmarks/jax_paper_loop.py constants.npz
"""

from __future__ import annotations

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update('jax_enable_x64', True)


def build(c):  # noqa: C901 - one closed loop, written out
    P, NOM, Q, LAW, RUN = (
        jnp.asarray(c[k]) for k in ('plant', 'nominal', 'reference', 'law', 'run')
    )
    h, vx = float(c['run'][0]), float(c['run'][6])

    def tire(b, cc, d, a):
        return d * jnp.sin(cc * jnp.arctan(b * a))

    def accel(p, v, wt, wi, th, df, fz, mz):
        lf, lr, lp, lfi, li = p[9], p[10], p[11], p[12], p[13]
        t = p[14:23]
        ff = tire(t[0], t[1], t[2], df - (v + lf * wt) / vx)
        fr = tire(t[3], t[4], t[5], -(v - lr * wt) / vx)
        fi = tire(t[6], t[7], t[8], -th - (v - lp * wt - li * wi) / vx)
        mw = (p[25] * vx) * wt
        r1 = (p[23] * vx) * wt + ff + fr + fi + fz
        r2 = lp * mw + lf * ff - lr * fr - lp * fi + lf * fz + mz
        r3 = lfi * mw - li * fi
        return (
            p[0] * r1 + p[1] * r2 + p[2] * r3,
            p[3] * r1 + p[4] * r2 + p[5] * r3,
            p[6] * r1 + p[7] * r2 + p[8] * r3,
        )

    def ref_deriv(y, w, dd):
        ff = tire(Q[4], Q[5], Q[6], dd - (y + Q[0] * w) / vx)
        fr = tire(Q[7], Q[8], Q[9], -(y - Q[1] * w) / vx)
        return -vx * w + (ff + fr) / Q[2], (Q[0] * ff - Q[1] * fr) / Q[3]

    def ref_step(y0, y1, d0, slope):
        db, de = d0 + slope * 0.5 * h, d0 + slope * h
        a = ref_deriv(y0, y1, d0)
        b = ref_deriv(y0 + 0.5 * h * a[0], y1 + 0.5 * h * a[1], db)
        cc = ref_deriv(y0 + 0.5 * h * b[0], y1 + 0.5 * h * b[1], db)
        d = ref_deriv(y0 + h * cc[0], y1 + h * cc[1], de)
        return (
            y0 + h / 6 * (a[0] + 2 * b[0] + 2 * cc[0] + d[0]),
            y1 + h / 6 * (a[1] + 2 * b[1] + 2 * cc[1] + d[1]),
        )

    def plant_step(x, d0, slope, mz):
        v, wt, wi, th, psi, px, py = x
        half, h6 = 0.5 * h, h / 6
        db, de = d0 + slope * half, d0 + slope * h
        a = accel(P, v, wt, wi, th, d0, 0.0, mz)
        a3 = wt - wi
        v2, wt2, wi2, th2 = v + half * a[0], wt + half * a[1], wi + half * a[2], th + half * a3
        b = accel(P, v2, wt2, wi2, th2, db, 0.0, mz)
        b3 = wt2 - wi2
        v3, wt3, wi3, th3 = v + half * b[0], wt + half * b[1], wi + half * b[2], th + half * b3
        cc = accel(P, v3, wt3, wi3, th3, db, 0.0, mz)
        c3 = wt3 - wi3
        v4, wt4, wi4, th4 = v + h * cc[0], wt + h * cc[1], wi + h * cc[2], th + h * c3
        e = accel(P, v4, wt4, wi4, th4, de, 0.0, mz)
        e3 = wt4 - wi4
        p2, p3, p4 = psi + half * wt, psi + half * wt2, psi + h * wt3
        xs = [vx * jnp.cos(q) - u * jnp.sin(q) for q, u in ((psi, v), (p2, v2), (p3, v3), (p4, v4))]
        ys = [vx * jnp.sin(q) + u * jnp.cos(q) for q, u in ((psi, v), (p2, v2), (p3, v3), (p4, v4))]
        return (
            v + h6 * (a[0] + 2 * b[0] + 2 * cc[0] + e[0]),
            wt + h6 * (a[1] + 2 * b[1] + 2 * cc[1] + e[1]),
            wi + h6 * (a[2] + 2 * b[2] + 2 * cc[2] + e[2]),
            th + h6 * (a3 + 2 * b3 + 2 * c3 + e3),
            psi + h6 * (wt + 2 * wt2 + 2 * wt3 + wt4),
            px + h6 * (xs[0] + 2 * xs[1] + 2 * xs[2] + xs[3]),
            py + h6 * (ys[0] + 2 * ys[1] + 2 * ys[2] + ys[3]),
        )

    def twist(c1, c2, y, nu, l1, l2):
        b = y - c1 - h * c2 - h * nu
        h2l2 = h * h * l2
        c2 = c2 + h * l2 * jnp.clip(b / h2l2, -1.0, 1.0)
        r = jnp.maximum(jnp.abs(b) - h2l2, 0.0)
        q = 2.0 * r / (h * l1 + jnp.sqrt(h * h * l1 * l1 + 4.0 * r))
        return y - jnp.copysign(q * q, b), c2

    def clip_rate(v, prev, mag, step):
        lo, hi = jnp.maximum(-mag, prev - step), jnp.minimum(mag, prev + step)
        out = ~((lo <= v) & (v <= hi))
        return jnp.where(out, jnp.clip(v, lo, hi), v), out

    def tick(carry, inp):
        x, r, chi, nu, integ, lim, k = carry
        dd_prev, dd, dn = inp
        r = jax.lax.cond(
            k > 0, lambda r: ref_step(r[0], r[1], dd_prev, (dd - dd_prev) / h), lambda r: r, r
        )
        rd = ref_deriv(r[0], r[1], dd)
        ey, ez = x[0] - r[0], x[1] - r[1]
        cy = twist(chi[0], chi[1], ey, nu[0], LAW[14], LAW[15])
        cz = twist(chi[2], chi[3], ez, nu[1], LAW[16], LAW[17])
        chi = jax.lax.cond(
            k > 0,
            lambda _: (cy[0], cy[1], cz[0], cz[1]),
            lambda _: (ey, 0.0 * ey, ez, 0.0 * ez),
            None,
        )
        phi = accel(NOM, x[0], x[1], x[2], x[3], dd, 0.0, 0.0)
        ay = -LAW[1] * ey - LAW[2] * integ[0] + rd[0] - chi[1] - phi[0]
        az = -LAW[3] * ez - LAW[4] * integ[1] + rd[1] - chi[3] - phi[1]
        fdes = NOM[30] * ay + NOM[31] * az
        mdes = NOM[32] * ay + NOM[33] * az
        tb, tc, td = LAW[9], LAW[10], LAW[11]
        alpha_d = dd - (x[0] + NOM[9] * x[1]) / vx
        f_d = tire(tb, tc, td, alpha_d)
        ratio = (f_d + fdes) / td
        sat = jnp.abs(ratio) >= 1.0
        dc = (
            jnp.where(
                sat,
                jnp.copysign(LAW[12], ratio),
                jnp.tan(jnp.arcsin(jnp.where(sat, 0.0, ratio)) / tc) / tb,
            )
            - alpha_d
        )
        dc, o1 = clip_rate(dc, lim[0], LAW[5], LAW[6])
        force = tire(tb, tc, td, alpha_d + dc) - f_d
        mz, o2 = clip_rate(mdes, lim[1], LAW[7], LAW[8])
        sat = sat | o1 | o2
        integ = (
            jnp.where(sat, integ[0], integ[0] + h * ey),
            jnp.where(sat, integ[1], integ[1] + h * ez),
        )
        gy, gz = NOM[26] * force + NOM[27] * mz, NOM[28] * force + NOM[29] * mz
        nu = (phi[0] + gy - rd[0], phi[1] + gz - rd[1])
        x = plant_step(x, dd + dc, (dn - dd) / h, mz)
        return (x, r, chi, nu, integ, (dc, mz), k + 1), (ey, ez)

    z = jnp.float64(0.0)

    @jax.jit
    def run(road):
        carry = ((z,) * 7, (z, z), (z,) * 4, (z, z), (z, z), (z, z), jnp.int64(0))
        inp = (jnp.concatenate([road[:1], road[:-2]]), road[:-1], road[1:])
        _, (ey, ez) = jax.lax.scan(tick, carry, inp)
        return jnp.sqrt(jnp.mean(ey * ey)), jnp.sqrt(jnp.mean(ez * ez))

    return run


def main() -> None:
    c = np.load(sys.argv[1])
    road = jnp.asarray(c['road'])
    t0 = time.perf_counter()
    run = build(c)
    lowered = run.lower(road)
    compiled = lowered.compile()
    t_compile = time.perf_counter() - t0
    best = float('inf')
    for _ in range(5):
        t = time.perf_counter()
        ey, ez = compiled(road)
        ey.block_until_ready()
        best = min(best, time.perf_counter() - t)
    print(
        f'jax {jax.__version__}: compile {t_compile:.2f} s, loop {best * 1e3:.1f} ms, '
        f'rms e_y {float(ey):.4e} m/s, rms e_z {float(ez):.4e} rad/s'
    )


if __name__ == '__main__':
    main()
