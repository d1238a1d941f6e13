/* Event location and the jump rules: the one implementation in C, shared by
 * native_loop.c (the global loop) and async_dac.c (one integrator per agent).
 * Inserted in place of the #include by the Python builders, so the build hash
 * covers it.
 *
 * Contract (the readable reference is etdac.integrators.hybrid: _Locator,
 * _Run.determine_modes, _Run.apply_jump, _stop_inside):
 *
 *   indicators   ni values on a step's dense output, theta in [0, 1]; the first
 *                ng are guards g_k (crossed when g_k <= 0), the others switching
 *                functions s_k locked to the sign m_k (crossed when
 *                m_k s_k < -switch_tol).  Every indicator is the model's own
 *                function evaluated on the dense-output state, guards included.
 *   detection    on ns samples theta_m = (m + 1) / ns; the earliest sample index
 *                at which any indicator is crossed decides (samples after it
 *                are never needed: with a fill callback they are computed in
 *                order and only up to that index); every indicator
 *                crossed first at that sample is bracketed between the previous
 *                sample and it (Anderson-Bjorck, ab_bracket.h, to xtol in theta)
 *                in the shifted form (g, or m s + switch_tol), and the earliest
 *                right end wins.
 *   re-check     a dense polynomial need not be monotone between samples: every
 *                other indicator already crossed at the stop is bracketed too,
 *                repeatedly, until none is; the stop is the right end of the
 *                winning bracket, so every firing guard is <= 0 there.
 *   modes        m_k = sign(s_k) where |s_k| > switch_tol, else the sign of
 *                ds_k/dt, else unchanged; iterated (up to 4 times) because s may
 *                depend on m.
 *   simultaneity every guard <= 0 at the stop, or at the stop + simultaneity on
 *                the same dense output (extrapolating past the step by at most
 *                the window), fires in the same jump, in ascending order.
 *   storm        more than storm_events jumps within storm_window seconds end the
 *                run (EVENT_STORM).
 *   phases       the topology phase of time t is the last one whose start is
 *                <= t (right-continuous; times before the first start are in
 *                phase 0): ec_phase_at, the rule of etdac.model.layout.phase_index.
 *
 * The includer provides nothing; indicators are reached through callbacks.
 */
#include <math.h>

typedef struct {
  int ni, ng;                  /* indicators; the first ng are guards */
  const double *mode;          /* ni - ng locked signs of the switching functions */
  double switch_tol;
  const double *S;             /* raw samples: S[idx * s_ind + m * s_smp] at theta_m */
  long long s_ind, s_smp;
  long long ns;
  const double *thetas;        /* ns sample points */
  double (*value)(void *ctx, int idx, double th);  /* raw indicator idx at theta */
  void (*all)(void *ctx, double th, double *v);    /* all ni raw indicators at theta */
  void *ctx;
  void (*fill)(void *ctx, long long m);  /* NULL: S is complete; else writes sample m into S */
} EcIndicators;

/* One indicator in the shifted form the bracketing works on. */
typedef struct { const EcIndicators *E; int idx; double sign, shift; } Ind;

static void ec_ind(Ind *I, const EcIndicators *E, int idx) {
  I->E = E; I->idx = idx; I->sign = 1.0; I->shift = 0.0;
  if (idx >= E->ng) { I->sign = E->mode[idx - E->ng]; I->shift = E->switch_tol; }
}

static double ind_value(Ind *I, double th) {
  return I->sign * I->E->value(I->E->ctx, I->idx, th) + I->shift;
}

static int crossed(Ind *I, double v) { return I->idx < I->E->ng ? v <= 0.0 : v < 0.0; }

#include "ab_bracket.h"

static double ec_sample(const Ind *I, long long m) {
  const EcIndicators *E = I->E;
  return I->sign * E->S[I->idx * E->s_ind + m * E->s_smp] + I->shift;
}

typedef struct { int have, idx; double theta, width; long long iters; } EcStop;

/* Bracket indicator idx on [lo, hi] (sample mstar is its first crossed one); keep the earlier stop. */
static void ec_refine(const EcIndicators *E, int idx, double lo, long long mstar, double hi, double fhi,
                      double xtol, double h, EcStop *best) {
  Ind I;
  ec_ind(&I, E, idx);
  if (best->have && hi > best->theta && !crossed(&I, ind_value(&I, best->theta))) return; /* comes later */
  double flo = mstar > 0 ? ec_sample(&I, mstar - 1) : ind_value(&I, 0.0);
  double a, b;
  long long it;
  bracket(&I, lo, hi, flo, fhi, xtol, &a, &b, &it);
  best->iters += it;
  if (!best->have || b < best->theta) { best->theta = b; best->width = (b - a) * h; best->idx = idx; best->have = 1; }
}

/* The earliest stop of an accepted step of length h: 1 and *stop set, or 0.  v is scratch of ni. */
static int ec_earliest(const EcIndicators *E, double xtol, double h, double *v, EcStop *stop) {
  long long mstar = E->ns;
  stop->have = 0; stop->idx = -1; stop->theta = 2.0; stop->width = 0.0; stop->iters = 0;
  for (long long m = 0; m < E->ns && mstar == E->ns; m++) {
    if (E->fill) E->fill(E->ctx, m);
    for (int idx = 0; idx < E->ni; idx++) {
      Ind I;
      ec_ind(&I, E, idx);
      if (crossed(&I, ec_sample(&I, m))) { mstar = m; break; }
    }
  }
  if (mstar == E->ns) return 0;
  double lo = mstar == 0 ? 0.0 : E->thetas[mstar - 1], hi = E->thetas[mstar];
  for (int idx = 0; idx < E->ni; idx++) {
    Ind I;
    ec_ind(&I, E, idx);
    int first = 0;
    for (long long m = 0; m <= mstar; m++) {
      if (crossed(&I, ec_sample(&I, m))) { first = m == mstar; break; }
    }
    if (first) ec_refine(E, idx, lo, mstar, hi, ec_sample(&I, mstar), xtol, h, stop);
  }
  for (int rep = 0; rep < E->ni; rep++) {
    int late = 0;
    E->all(E->ctx, stop->theta, v);
    for (int idx = 0; idx < E->ni; idx++) {
      if (idx == stop->idx) continue;
      Ind I;
      ec_ind(&I, E, idx);
      double sv = I.sign * v[idx] + I.shift;
      if (crossed(&I, sv)) {
        late = 1;
        ec_refine(E, idx, lo, mstar, stop->theta, sv, xtol, h, stop);
      }
    }
    if (!late) break;
  }
  return 1;
}

/* Lock nm modes: eval(ctx, mode, s, rate) gives the switching functions and their rates at mode. */
static void ec_lock_modes(int nm, double switch_tol, double *mode,
                          void (*eval)(void *ctx, const double *mode, double *s, double *rate), void *ctx,
                          double *s, double *rate, double *trial) {
  for (int k = 0; k < nm; k++) trial[k] = mode[k];
  for (int it = 0; it < 4; it++) {
    int same = 1;
    eval(ctx, trial, s, rate);
    for (int k = 0; k < nm; k++) {
      double nw = fabs(s[k]) > switch_tol ? (s[k] > 0) - (s[k] < 0) : (rate[k] > 0) - (rate[k] < 0);
      if (nw == 0) nw = trial[k];
      if (nw != trial[k]) same = 0;
      s[k] = nw;
    }
    if (same) break;
    for (int k = 0; k < nm; k++) trial[k] = s[k];
  }
  for (int k = 0; k < nm; k++) mode[k] = trial[k];
}

/* The simultaneity rule: a guard fires when it is <= 0 at the stop or at the stop + window. */
static int ec_fires(double g_stop, double g_window) { return g_stop <= 0.0 || g_window <= 0.0; }

/* Jump times within the storm window: a ring of at most storm_events + 2 times. */
typedef struct { double *t; long long head, n, cap; } EcStorm;

/* Record a jump at t; 1 while at most max_events jumps lie within window, else 0 (a storm). */
static int ec_storm_push(EcStorm *R, double t, double window, long long max_events) {
  if (R->n == R->cap) { R->head = (R->head + 1) % R->cap; R->n--; }
  R->t[(R->head + R->n) % R->cap] = t;
  R->n++;
  while (R->n && R->t[R->head] < t - window) { R->head = (R->head + 1) % R->cap; R->n--; }
  return R->n <= max_events;
}

/* The phase of time t among n ascending phase starts (the contract's "phases"). */
static long long ec_phase_at(const double *starts, long long n, double t) {
  long long k = 0;
  for (long long i = 0; i < n; i++) if (t >= starts[i]) k = i;
  return k;
}
