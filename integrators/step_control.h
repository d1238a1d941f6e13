/* Step-size control of an embedded Runge-Kutta pair: the one implementation
 * in C, shared by native_loop.c (the global loop) and async_dac.c (one
 * integrator per agent).  Inserted in place of the #include by the Python
 * builders, so the build hash covers it.
 *
 * Contract (the readable reference is etdac.integrators.hybrid: _Run.error_norm,
 * _Run.initial_step and the accept/reject arithmetic of _loop):
 *
 *   error norm      sc_i = atol + rtol max(|y0_i|, |y1_i|) over the n states;
 *                   RMS:    ||err / sc||_2 / sqrt(n)
 *                   DOP853: e5^2 / sqrt((e5^2 + 0.01 e3^2) n) with e5, e3 the
 *                           norms of the two error estimates (Hairer's DOP853);
 *                   a non-finite y1 counts as an infinite error.
 *   accept          err <= 1.  Next step h * min(10, 0.9 err^(-1/(q+1))), q the
 *                   order of the error estimate; 10 when err = 0; at most h
 *                   (factor <= 1) right after a rejection.
 *   reject          h * max(0.2, 0.9 err^(-1/(q+1))); 0.2 for a non-finite err.
 *   initial step    Hairer-Norsett-Wanner (as scipy's select_initial_step), with
 *                   h0 capped by the distance to the end of the horizon and the
 *                   result by max_step; first_step > 0 overrides it.
 *   round-off floor a step or a distance to a time event below
 *                   16 ulp(max(|t|, 1)) is no step: land on the event, or stop
 *                   with a step-size underflow.
 *
 * The includer provides nothing; the functions take plain arrays and a
 * right-hand-side callback.
 */
#include <math.h>

#define SC_SAFETY 0.9
#define SC_MIN_FACTOR 0.2
#define SC_MAX_FACTOR 10.0

typedef void (*sc_rhs_fn)(void *ctx, double t, const double *y, double *out);

static int sc_all_finite(const double *v, long long n) {
  for (long long i = 0; i < n; i++) if (!isfinite(v[i])) return 0;
  return 1;
}

/* e2 == NULL: RMS norm of e1; else the DOP853 combination of e1 (5th) and e2 (3rd order). */
static double sc_error_norm(long long n, const double *y0, const double *y1, const double *e1,
                            const double *e2, double atol, double rtol) {
  double s5 = 0.0, s3 = 0.0;
  if (!sc_all_finite(y1, n)) return INFINITY;
  for (long long i = 0; i < n; i++) {
    double a = fabs(y0[i]), b = fabs(y1[i]);
    double sc = atol + rtol * (a > b ? a : b);
    s5 += (e1[i] / sc) * (e1[i] / sc);
    if (e2) s3 += (e2[i] / sc) * (e2[i] / sc);
  }
  if (!e2) return sqrt(s5) / sqrt((double)n);
  if (s5 == 0.0 && s3 == 0.0) return 0.0;
  return s5 / sqrt((s5 + 0.01 * s3) * n);
}

/* Factor for the next step after an accepted one (err <= 1). */
static double sc_accept_factor(double err, double exponent, int prev_rejected) {
  double f = err == 0 ? SC_MAX_FACTOR : fmin(SC_MAX_FACTOR, SC_SAFETY * pow(err, exponent));
  return prev_rejected ? fmin(1.0, f) : f;
}

/* Factor for the retry after a rejected step (err > 1). */
static double sc_reject_factor(double err, double exponent) {
  return isfinite(err) ? fmax(SC_MIN_FACTOR, SC_SAFETY * pow(err, exponent)) : SC_MIN_FACTOR;
}

/* Steps and distances below this are round-off at time t. */
static double sc_roundoff(double t) {
  double big = fmax(fabs(t), 1.0);
  return 16 * (nextafter(big, INFINITY) - big);
}

/* Hairer-Norsett-Wanner initial step from (t, y); f0, f1, yy are scratch of n. */
static double sc_initial_step(long long n, double t, const double *y, double to_end, int order, double atol,
                              double rtol, double max_step, double first_step, sc_rhs_fn f, void *ctx,
                              double *f0, double *f1, double *yy) {
  double d0 = 0, d1 = 0, d2 = 0, h0, h1, sc;
  if (first_step > 0) return first_step;
  f(ctx, t, y, f0);
  for (long long i = 0; i < n; i++) {
    sc = atol + rtol * fabs(y[i]);
    d0 += (y[i] / sc) * (y[i] / sc);
    d1 += (f0[i] / sc) * (f0[i] / sc);
  }
  d0 = sqrt(d0 / n); d1 = sqrt(d1 / n);
  h0 = (d0 < 1e-5 || d1 < 1e-5) ? 1e-6 : 0.01 * d0 / d1;
  if (h0 > to_end) h0 = to_end;
  for (long long i = 0; i < n; i++) yy[i] = y[i] + h0 * f0[i];
  f(ctx, t + h0, yy, f1);
  for (long long i = 0; i < n; i++) {
    sc = atol + rtol * fabs(y[i]);
    d2 += ((f1[i] - f0[i]) / sc) * ((f1[i] - f0[i]) / sc);
  }
  d2 = sqrt(d2 / n) / h0;
  if (d1 <= 1e-15 && d2 <= 1e-15) h1 = fmax(1e-6, h0 * 1e-3);
  else h1 = pow(0.01 / fmax(d1, d2), 1.0 / (order + 1));
  return fmin(fmin(100 * h0, h1), max_step);
}
