/* The paper's closed loop in C: the reference the compiled kernels are measured against.
 *
 * One control tick per 1 ms, the same stages and evaluations as the package's kernels
 * (tractor_hosm_ros/core/kernels.py, function tick): the sensors' truth (one plant
 * evaluation), the ideal tractor advanced by RK4 and its derivative, the super-twisting
 * estimator, the cancelling law with the nominal drift (one plant evaluation), the AFS
 * inversion and the limiter on the nominal Pacejka tyre, the ground truth (one plant
 * evaluation), then the plant advanced by RK4 with its pose. Exact sensors and actuators,
 * constant speed, flat ground, angle form, first-order hold of the driver's angle.
 *
 * Input (argv[1]): a text file of numbers written by benchmarks/bench_engines.py from the
 * package's records: the plant, nominal plant, reference, law and run constants (each its
 * count first), the tick count T, then T + 1 driver road-wheel angles. Output: RMS e_y, RMS e_z and the
 * fastest loop time of argv[2] repetitions.
 *
 * Build: cc -O2 -o paper_loop paper_loop.c -lm
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

enum { P_LF = 9, P_LR, P_LP, P_LFI, P_LI, P_TIRES, P_NEG_M = 23, P_MT, P_MI, P_G, P_GINV = 30 };
enum { L_KPY = 1, L_KIY, L_KPZ, L_KIZ, L_AFS_MAX, L_AFS_STEP, L_MZ_MAX, L_MZ_STEP, L_TB, L_TC,
       L_TD, L_TAMAX, L_FORCE, L_L1Y, L_L2Y, L_L1Z, L_L2Z };

static double P[34], NOM[34], Q[10], LAW[64], RUN[64];

static double tire(double b, double c, double d, double a) { return d * sin(c * atan(b * a)); }

static void accel(const double *p, double v, double wt, double wi, double th, double df,
                  double fz, double mz, double vx, double out[3]) {
  double lf = p[P_LF], lr = p[P_LR], lp = p[P_LP], lfi = p[P_LFI], li = p[P_LI];
  const double *t = p + P_TIRES;
  double ff = tire(t[0], t[1], t[2], df - (v + lf * wt) / vx);
  double fr = tire(t[3], t[4], t[5], -(v - lr * wt) / vx);
  double fi = tire(t[6], t[7], t[8], -th - (v - lp * wt - li * wi) / vx);
  double mw = (p[P_MI] * vx) * wt;
  double r1 = (p[P_NEG_M] * vx) * wt + ff + fr + fi + fz;
  double r2 = lp * mw + lf * ff - lr * fr - lp * fi + lf * fz + mz;
  double r3 = lfi * mw - li * fi;
  out[0] = p[0] * r1 + p[1] * r2 + p[2] * r3;
  out[1] = p[3] * r1 + p[4] * r2 + p[5] * r3;
  out[2] = p[6] * r1 + p[7] * r2 + p[8] * r3;
}

static void ref_deriv(double y, double w, double dd, double vx, double out[2]) {
  double lf = Q[0], lr = Q[1];
  double ff = tire(Q[4], Q[5], Q[6], dd - (y + lf * w) / vx);
  double fr = tire(Q[7], Q[8], Q[9], -(y - lr * w) / vx);
  out[0] = -vx * w + (ff + fr) / Q[2];
  out[1] = (lf * ff - lr * fr) / Q[3];
}

static void ref_step(double r[2], double h, double d0, double slope, double vx) {
  double a[2], b[2], c[2], d[2], db = d0 + slope * 0.5 * h, de = d0 + slope * h;
  ref_deriv(r[0], r[1], d0, vx, a);
  ref_deriv(r[0] + 0.5 * h * a[0], r[1] + 0.5 * h * a[1], db, vx, b);
  ref_deriv(r[0] + 0.5 * h * b[0], r[1] + 0.5 * h * b[1], db, vx, c);
  ref_deriv(r[0] + h * c[0], r[1] + h * c[1], de, vx, d);
  r[0] += h / 6.0 * (a[0] + 2.0 * b[0] + 2.0 * c[0] + d[0]);
  r[1] += h / 6.0 * (a[1] + 2.0 * b[1] + 2.0 * c[1] + d[1]);
}

static void plant_step(double x[7], double h, double d0, double slope, double fz, double mz,
                       double vx) {
  double v = x[0], wt = x[1], wi = x[2], th = x[3], psi = x[4], half = 0.5 * h, h6 = h / 6.0;
  double a[3], b[3], c[3], e[3], db = d0 + slope * half, de = d0 + slope * h;
  accel(P, v, wt, wi, th, d0, fz, mz, vx, a);
  double a3 = wt - wi, v2 = v + half * a[0], wt2 = wt + half * a[1], wi2 = wi + half * a[2],
         th2 = th + half * a3;
  accel(P, v2, wt2, wi2, th2, db, fz, mz, vx, b);
  double b3 = wt2 - wi2, v3 = v + half * b[0], wt3 = wt + half * b[1], wi3 = wi + half * b[2],
         th3 = th + half * b3;
  accel(P, v3, wt3, wi3, th3, db, fz, mz, vx, c);
  double c3 = wt3 - wi3, v4 = v + h * c[0], wt4 = wt + h * c[1], wi4 = wi + h * c[2],
         th4 = th + h * c3;
  accel(P, v4, wt4, wi4, th4, de, fz, mz, vx, e);
  double e3 = wt4 - wi4;
  double p2 = psi + half * wt, p3 = psi + half * wt2, p4 = psi + h * wt3;
  double xa = vx * cos(psi) - v * sin(psi), ya = vx * sin(psi) + v * cos(psi);
  double xb = vx * cos(p2) - v2 * sin(p2), yb = vx * sin(p2) + v2 * cos(p2);
  double xc = vx * cos(p3) - v3 * sin(p3), yc = vx * sin(p3) + v3 * cos(p3);
  double xd = vx * cos(p4) - v4 * sin(p4), yd = vx * sin(p4) + v4 * cos(p4);
  x[4] = psi + h6 * (wt + 2.0 * wt2 + 2.0 * wt3 + wt4);
  x[5] += h6 * (xa + 2.0 * xb + 2.0 * xc + xd);
  x[6] += h6 * (ya + 2.0 * yb + 2.0 * yc + yd);
  x[0] = v + h6 * (a[0] + 2.0 * b[0] + 2.0 * c[0] + e[0]);
  x[1] = wt + h6 * (a[1] + 2.0 * b[1] + 2.0 * c[1] + e[1]);
  x[2] = wi + h6 * (a[2] + 2.0 * b[2] + 2.0 * c[2] + e[2]);
  x[3] = th + h6 * (a3 + 2.0 * b3 + 2.0 * c3 + e3);
}

static void twist(double *c1, double *c2, double y, double nu, double h, double l1, double l2) {
  double b = y - *c1 - h * *c2 - h * nu, h2l2 = h * h * l2, s = b / h2l2;
  *c2 += h * l2 * (s > 1.0 ? 1.0 : (s < -1.0 ? -1.0 : s));
  double r = fabs(b) - h2l2;
  if (r < 0.0) r = 0.0;
  double q = 2.0 * r / (h * l1 + sqrt(h * h * l1 * l1 + 4.0 * r));
  *c1 = y - copysign(q * q, b);
}

static double clip_rate(double v, double prev, double mag, double step, int *out) {
  double lo = fmax(-mag, prev - step), hi = fmin(mag, prev + step);
  if (lo <= v && v <= hi) return v;
  *out = 1;
  return fmin(hi, fmax(lo, v));
}

/* The closed loop over T ticks; returns the sums of e_y^2 and e_z^2. */
static void loop(long T, const double *road, double sums[2]) {
  double h = RUN[0], vx = RUN[6], x[7] = {0}, r[2] = {0}, chi[4] = {0}, nu[2] = {0};
  double iy = 0, iz = 0, dcp = 0, mzp = 0, prev_dc = 0, prev_mz = 0, d_end = 0, acc[3];
  double ey2 = 0, ez2 = 0;
  for (long k = 0; k < T; k++) {
    double dd = road[k], dn = road[k + 1];
    accel(P, x[0], x[1], x[2], x[3], d_end + prev_dc, 0.0, prev_mz, vx, acc); /* sensors */
    double a_y = acc[0] + vx * x[1];
    (void)a_y;
    if (k > 0) ref_step(r, h, road[k - 1], (dd - road[k - 1]) / h, vx);
    double rd[2];
    ref_deriv(r[0], r[1], dd, vx, rd);
    double ey = x[0] - r[0], ez = x[1] - r[1];
    if (k == 0) { chi[0] = ey; chi[2] = ez; }
    else {
      twist(&chi[0], &chi[1], ey, nu[0], h, LAW[L_L1Y], LAW[L_L2Y]);
      twist(&chi[2], &chi[3], ez, nu[1], h, LAW[L_L1Z], LAW[L_L2Z]);
    }
    double phi[3];
    accel(NOM, x[0], x[1], x[2], x[3], dd, 0.0, 0.0, vx, phi);
    double ay = -LAW[L_KPY] * ey - LAW[L_KIY] * iy + rd[0] - chi[1] - phi[0];
    double az = -LAW[L_KPZ] * ez - LAW[L_KIZ] * iz + rd[1] - chi[3] - phi[1];
    double fdes = NOM[P_GINV] * ay + NOM[P_GINV + 1] * az;
    double mdes = NOM[P_GINV + 2] * ay + NOM[P_GINV + 3] * az;
    double tb = LAW[L_TB], tc = LAW[L_TC], td = LAW[L_TD];
    double alpha_d = dd - (x[0] + NOM[P_LF] * x[1]) / vx, f_d = tire(tb, tc, td, alpha_d);
    double ratio = (f_d + fdes) / td, dc;
    int sat = fabs(ratio) >= 1.0;
    dc = (sat ? copysign(LAW[L_TAMAX], ratio) : tan(asin(ratio) / tc) / tb) - alpha_d;
    dc = clip_rate(dc, dcp, LAW[L_AFS_MAX], LAW[L_AFS_STEP], &sat);
    double force = tire(tb, tc, td, alpha_d + dc) - f_d;
    double mz = clip_rate(mdes, mzp, LAW[L_MZ_MAX], LAW[L_MZ_STEP], &sat);
    dcp = dc; mzp = mz;
    if (!sat) { iy += h * ey; iz += h * ez; }
    double gy = NOM[P_G] * force + NOM[P_G + 1] * mz, gz = NOM[P_G + 2] * force + NOM[P_G + 3] * mz;
    nu[0] = phi[0] + gy - rd[0]; nu[1] = phi[1] + gz - rd[1];
    accel(P, x[0], x[1], x[2], x[3], dd + dc, 0.0, mz, vx, acc); /* ground truth */
    volatile double delta_y = acc[0] - phi[0] - gy;
    (void)delta_y;
    ey2 += ey * ey; ez2 += ez * ez;
    plant_step(x, h, dd + dc, (dn - dd) / h, 0.0, mz, vx);
    prev_dc = dc; prev_mz = mz; d_end = dn;
  }
  sums[0] = ey2; sums[1] = ez2;
}

static int read_n(FILE *f, double *a, long n) {
  for (long i = 0; i < n; i++) if (fscanf(f, "%lf", &a[i]) != 1) return 0;
  return 1;
}

/* An array written as its count, then its values; at most `cap` of them. */
static int read_counted(FILE *f, double *a, long cap) {
  long n;
  return fscanf(f, "%ld", &n) == 1 && n <= cap && read_n(f, a, n);
}

int main(int argc, char **argv) {
  if (argc < 3) { fprintf(stderr, "usage: paper_loop INPUT REPEATS\n"); return 2; }
  FILE *f = fopen(argv[1], "r");
  long T;
  if (!f || !read_counted(f, P, 34) || !read_counted(f, NOM, 34) || !read_counted(f, Q, 10)
      || !read_counted(f, LAW, 64) || !read_counted(f, RUN, 64) || fscanf(f, "%ld", &T) != 1) {
    fprintf(stderr, "bad input\n");
    return 2;
  }
  double *road = malloc(sizeof(double) * (T + 1));
  if (!read_n(f, road, T + 1)) { fprintf(stderr, "bad input\n"); return 2; }
  double best = 1e30, sums[2];
  for (int rep = 0; rep < atoi(argv[2]); rep++) {
    struct timespec a, b;
    clock_gettime(CLOCK_MONOTONIC, &a);
    loop(T, road, sums);
    clock_gettime(CLOCK_MONOTONIC, &b);
    double s = (b.tv_sec - a.tv_sec) + 1e-9 * (b.tv_nsec - a.tv_nsec);
    if (s < best) best = s;
  }
  printf("%.6e %.6e %.6e\n", sqrt(sums[0] / T), sqrt(sums[1] / T), best);
  return 0;
}
