/* The hybrid event loop of etdac.integrators.hybrid, in C.
 *
 * This file is compiled together with CasADi-generated code for one
 * HybridSystem (see native.py), which defines before this point:
 *   NX NG NM NP NPH ND NS NERR ERRNORM_DOP853 ORDER ERROR_ORDER N_ALL_STAGES
 *   and the tables STEP[] (the step without indicator samples), IND[], RATE[],
 *   RHS[], DIND[] (the indicators on a step's dense output; one per phase),
 *   IND1[] (each indicator alone on the dense output), GUARD[] (per phase), JUMPS with their
 *   *_WORK counterparts.
 * The per-step rules -- step-size control, error norm, initial step, event
 * detection on the dense output, bracketing and re-check, mode locking, the
 * simultaneity and storm rules -- are not written here but in step_control.h
 * and event_core.h, which async_dac.c includes too; this file is the loop
 * around them (records, jumps, time events) for the global state.  It mirrors
 * hybrid.py, the readable reference, so both paths locate the same events; it
 * exists because a Python call into CasADi costs tens of microseconds and a
 * run makes hundreds of thousands of them.
 */
#include <limits.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "loop_codes.h"
#include "step_control.h"
#include "event_core.h"
#include "buffers.h"

typedef int (*ca_fun)(const double **, double **, long long *, double *, int);
typedef int (*ca_work)(long long *, long long *, long long *, long long *);

typedef struct {
  double rtol, atol, root_tol, simultaneity, switch_tol, max_step, first_step;
  long long max_steps;
  double storm_window;
  long long storm_events;
  int store_dense;
  long long progress_every;
  double sample_dt; /* > 0: also sample the state on the grid k * sample_dt */
  double max_memory; /* bytes the result buffers may take (the memory budget) */
  double chunk_dt; /* > 0: hand the recorded output out every chunk_dt s of simulated time (flush_chunk) */
  const volatile int *halt; /* non-NULL: read instead of calling progress(t, 0) every POLL_EVERY passes, so a
                               loop in its own thread polls without taking the interpreter lock; != 0 stops it */
} Settings;

typedef struct {
  long long steps, rejected_steps, flow_evaluations, function_calls, jumps, guard_firings,
      switch_stops, time_event_stops, root_iterations;
  double max_root_bracket;
} Stats;

typedef struct {
  /* steps */
  long long n_steps, cap_steps;
  double *t0, *h, *y0, *G;
  long long *j, *phase;
  signed char *mode;
  /* jumps; with dense output also what each changed (the firing agents' x_hat_i, f_i): jump k set
   * the entries jwhere[jvstart[k] ..< jvstart[k + 1]] to jvals[...], not two copies of the state */
  long long n_jumps, cap_jumps, n_fired, cap_fired, n_vals, cap_vals;
  double *jt, *jbracket, *jvals;
  long long *jstart, *jcount, *fired, *jvstart, *jwhere;
  /* end */
  double t_end;
  double x_end[NX > 0 ? NX : 1];
  int termination; /* a LOOP_* code of loop_codes.h */
  Stats stats;
  /* grid samples (sample_dt > 0) */
  long long n_samples, cap_samples;
  double *st, *sx;
  long long *sj;
} Result;

/* Called with (t, 1) every progress_every steps, with (t, 0) every
 * POLL_EVERY loop passes and, with chunk_dt > 0, with (t, 2) when a chunk of
 * the output is ready (flush_chunk); a non-zero return stops the run (LOOP_INTERRUPTED).
 * This is how SIGINT/SIGTERM reach a loop that never returns to Python: the
 * signal handler runs inside the callback, which reports it by its return
 * value (an exception cannot cross a ctypes callback). */
typedef int (*progress_cb)(double, int);
#define POLL_EVERY 4096

/* ---- work memory for generated functions ------------------------------ */
/* Per run, not per process: ctypes releases the GIL, so two threads may run
 * two simulations of one library at once.  Sized by the generated functions'
 * own *_work reports (sz_arg may exceed the inputs: nested calls use it). */
typedef struct {
  const double **arg;
  double **res;
  long long *iw;
  double *w;
  long long n_arg, n_res, n_iw, n_w;
  int failed; /* a generated call returned non-zero (sticky: the loop ends with LOOP_FUNCTION_FAILED) */
} Work;

/* Grow one array of ``*n`` elements of ``size`` bytes to ``want``: 0, or -1 out of memory. */
static int grow_work(void **a, long long *n, long long want, size_t size) {
  if (want <= *n) return 0;
  if (want < 0 || (size_t)want > (SIZE_MAX - 1) / size - 1) return -1;
  void *q = realloc(*a, size * (size_t)(want + 1));
  if (!q) return -1;
  *a = q; *n = want;
  return 0;
}

/* 0 on success, -1 when the work function fails or the arrays cannot be allocated. */
static int ensure_work(Work *W, ca_work wf) {
  long long a = 0, r = 0, iw = 0, w = 0;
  if (wf(&a, &r, &iw, &w)) return -1;
  if (grow_work((void **)&W->arg, &W->n_arg, a, sizeof(double *))) return -1;
  if (grow_work((void **)&W->res, &W->n_res, r, sizeof(double *))) return -1;
  if (grow_work((void **)&W->iw, &W->n_iw, iw, sizeof(long long))) return -1;
  if (grow_work((void **)&W->w, &W->n_w, w, sizeof(double))) return -1;
  return 0;
}

static void free_work(Work *W) { free(W->arg); free(W->res); free(W->iw); free(W->w); }

/* arg and res are NULL-terminated lists of dense buffers (at most sz_arg / sz_res of them). */
static void call(Work *W, ca_fun f, const double **arg, double **res) {
  int i;
  for (i = 0; arg[i] != NULL; i++) if (i < W->n_arg) W->arg[i] = arg[i];
  if (i > W->n_arg) { W->failed = 1; return; }
  for (i = 0; res[i] != NULL; i++) if (i < W->n_res) W->res[i] = res[i];
  if (i > W->n_res) { W->failed = 1; return; }
  if (f(W->arg, W->res, W->iw, W->w, 0)) W->failed = 1;
}

/* ---- the run ------------------------------------------------------------ */
typedef struct {
  const Settings *s;
  Result *r;
  const double *p; /* NP parameters: an input of every generated function */
  double t, x[NX > 0 ? NX : 1], mode[NM > 0 ? NM : 1];
  long long j, phase;
  const double *tev; long long n_tev, tev_idx;
  const double *phase_starts; long long n_phases;
  EcStorm storm;
  double thetas[NS];
  int have_last; double last_h, last_G[NX * ND > 0 ? NX * ND : 1], last_x0[NX > 0 ? NX : 1];
  double exponent;
  long long storm_events;
  long long next_sample; /* index k of the next grid time k * sample_dt */
  double mem_used; /* bytes of all result tables, against s->max_memory */
  double mem_steps, mem_jumps, mem_fired, mem_samples, mem_vals; /* each table's share */
  Work work;
  long long chunk_k; /* chunks handed out so far (flush_chunk) */
} Run;

/* y0 + sum_k G[:, k] theta^(k+1).  G is column-major (NX x ND), as CasADi
 * writes dense matrices.  The powers come first and each component is summed
 * from the lowest term, the order CompiledSystem.dense_indicators generates,
 * so both give the same state bit for bit; restrict and the component loop
 * innermost let the compiler vectorise it. */
static void dense(const double *restrict y0, const double *restrict G, double th, double *restrict out) {
  double pw[ND > 0 ? ND : 1], p = th;
  for (int k = 0; k < ND; k++) { pw[k] = p; p *= th; }
  for (int i = 0; i < NX; i++) {
    double acc = y0[i];
    for (int k = 0; k < ND; k++) acc += G[k * NX + i] * pw[k];
    out[i] = acc;
  }
}

static void indicators(Run *run, double t, const double *x, const double *m, double *out) {
  const double *arg[5] = {&t, x, m, run->p, NULL};
  double *res[2] = {out, NULL};
  call(&run->work, IND[run->phase], arg, res);
  run->r->stats.function_calls++;
}

static void guards(Run *run, double t, const double *x, double *out) {
  const double *arg[4] = {&t, x, run->p, NULL};
  double *res[2] = {out, NULL};
  call(&run->work, GUARD[run->phase], arg, res);
  run->r->stats.function_calls++;
}

/* Switching functions and their rates at mode m (the callback of ec_lock_modes). */
static void mode_eval(void *ctx, const double *m, double *sw, double *rate) {
  Run *run = ctx;
  double ind[NG + NM + 1];
  const double *arg[5] = {&run->t, run->x, m, run->p, NULL};
  double *res[2] = {rate, NULL};
  indicators(run, run->t, run->x, m, ind);
  call(&run->work, RATE[run->phase], arg, res);
  run->r->stats.function_calls++;
  memcpy(sw, ind + NG, sizeof(double) * NM);
}

static void determine_modes(Run *run) {
  double sw[NM + 1], rate[NM + 1], trial[NM + 1];
  if (NM == 0) return;
  ec_lock_modes(NM, run->s->switch_tol, run->mode, mode_eval, run, sw, rate, trial);
}

/* Resize every array of a table (now ``*table`` bytes) to ``cap`` rows of their
 * row sizes: -1 out of memory (or a size that would wrap), -2 over the budget. */
static int resize(Run *run, double *table, void **arrs[], const size_t rowbytes[], int n, long long cap) {
  double want = 0;
  for (int i = 0; i < n; i++) {  /* refuse sizes that would wrap around size_t */
    if (cap < 0 || (size_t)cap > (SIZE_MAX - 1) / rowbytes[i]) return -1;
    want += (double)rowbytes[i] * (double)cap;
  }
  if (run->mem_used - *table + want > run->s->max_memory) return -2;
  run->mem_used += want - *table;
  *table = want;
  for (int i = 0; i < n; i++) {
    void *q = realloc(*arrs[i], rowbytes[i] * (size_t)cap + 1);
    if (!q) return -1;
    *arrs[i] = q;
  }
  return 0;
}

/* Grid samples inside [t, t + h): the state on k * sample_dt from this step's dense output. */
static int sample_step(Run *run, double h, const double *G) {
  Result *r = run->r;
  double dt = run->s->sample_dt;
  if (dt <= 0) return 0;
  for (;;) {
    double ts = run->next_sample * dt;
    if (ts >= run->t + h) break;
    if (ts >= run->t) {
      long long n = r->n_samples;
      if (n + 1 > r->cap_samples) {
        long long nc = next_cap(r->cap_samples, n + 1, sizeof(double) * (2.0 + NX));
        void **arrs[] = {(void **)&r->st, (void **)&r->sj, (void **)&r->sx};
        size_t rows[] = {sizeof(double), sizeof(long long), sizeof(double) * NX};
        int rc = resize(run, &run->mem_samples, arrs, rows, 3, nc);
        if (rc) return rc;
        r->cap_samples = nc;
      }
      r->st[n] = ts;
      r->sj[n] = run->j;
      dense(run->x, G, h > 0 ? (ts - run->t) / h : 0.0, r->sx + n * NX);
      r->n_samples = n + 1;
    }
    run->next_sample++;
  }
  return 0;
}

static int record(Run *run, double h, const double *G) {
  Result *r = run->r;
  long long n = r->n_steps;
  int rc = sample_step(run, h, G);
  if (rc) return rc;
  if (!run->s->store_dense) return 0; /* long runs: only the event log and the samples */
  if (n + 1 > r->cap_steps) {
    long long nc = next_cap(r->cap_steps, n + 1, sizeof(double) * (4.0 + NX * (1.0 + ND)) + (NM > 0 ? NM : 1));
    void **arrs[] = {(void **)&r->t0, (void **)&r->h, (void **)&r->j, (void **)&r->phase, (void **)&r->mode,
                     (void **)&r->y0, (void **)&r->G};
    size_t rows[] = {sizeof(double), sizeof(double), sizeof(long long), sizeof(long long), NM > 0 ? NM : 1,
                     sizeof(double) * NX, sizeof(double) * NX * ND};
    rc = resize(run, &run->mem_steps, arrs, rows, 7, nc);
    if (rc) return rc;
    r->cap_steps = nc;
  }
  r->t0[n] = run->t;
  r->h[n] = h;
  r->j[n] = run->j;
  r->phase[n] = run->phase;
  for (int k = 0; k < NM; k++) r->mode[n * NM + k] = (signed char)run->mode[k];
  memcpy(r->y0 + n * NX, run->x, sizeof(double) * NX);
  /* stored row-major (NX x ND), like the Python path */
  for (int i = 0; i < NX; i++)
    for (int k = 0; k < ND; k++) r->G[(n * NX + i) * ND + k] = G[k * NX + i];
  r->n_steps = n + 1;
  return 0;
}

static int apply_jump(Run *run, const int *fired, int nf, double bracket) {
  Result *r = run->r;
  double before[NX > 0 ? NX : 1], J[NX * NG > 0 ? NX * NG : 1];
  int q;
  memcpy(before, run->x, sizeof(double) * NX);
  for (q = 0; q < nf; q++) {
    const double *arg[4] = {&run->t, run->x, run->p, NULL};
    double *res[2] = {J, NULL};
    call(&run->work, JUMPS, arg, res);
    r->stats.function_calls++;
    memcpy(run->x, J + (long long)fired[q] * NX, sizeof(double) * NX);
  }
  long long n = r->n_jumps;
  if (n + 1 > r->cap_jumps) {
    long long nc = next_cap(r->cap_jumps, n + 1, sizeof(double) * (4.0 + (run->s->store_dense ? 1.0 : 0.0)));
    void **arrs[] = {(void **)&r->jt, (void **)&r->jbracket, (void **)&r->jstart, (void **)&r->jcount,
                     (void **)&r->jvstart};
    size_t rows[] = {sizeof(double), sizeof(double), sizeof(long long), sizeof(long long), sizeof(long long)};
    int rc = resize(run, &run->mem_jumps, arrs, rows, run->s->store_dense ? 5 : 4, nc);
    if (rc) return rc;
    r->cap_jumps = nc;
  }
  if (r->n_fired + nf > r->cap_fired) {
    long long nc = next_cap(r->cap_fired, r->n_fired + nf, (double)sizeof(long long));
    void **arrs[] = {(void **)&r->fired};
    size_t rows[] = {sizeof(long long)};
    int rc = resize(run, &run->mem_fired, arrs, rows, 1, nc);
    if (rc) return rc;
    r->cap_fired = nc;
  }
  long long nch = 0; /* entries the jump changed: kept with the dense output */
  for (int i = 0; run->s->store_dense && i < NX; i++) nch += run->x[i] != before[i];
  if (r->n_vals + nch > r->cap_vals) {
    long long nc = next_cap(r->cap_vals, r->n_vals + nch, sizeof(double) + sizeof(long long));
    void **arrs[] = {(void **)&r->jvals, (void **)&r->jwhere};
    size_t rows[] = {sizeof(double), sizeof(long long)};
    int rc = resize(run, &run->mem_vals, arrs, rows, 2, nc);
    if (rc) return rc;
    r->cap_vals = nc;
  }
  run->j += 1;
  r->jt[n] = run->t;
  r->jbracket[n] = bracket;
  r->jstart[n] = r->n_fired;
  r->jcount[n] = nf;
  for (q = 0; q < nf; q++) r->fired[r->n_fired + q] = fired[q];
  r->n_fired += nf;
  if (run->s->store_dense) {
    r->jvstart[n] = r->n_vals;
    for (int i = 0; i < NX; i++)
      if (run->x[i] != before[i]) { r->jwhere[r->n_vals] = i; r->jvals[r->n_vals++] = run->x[i]; }
  }
  r->n_jumps = n + 1;
  r->stats.jumps++;
  r->stats.guard_firings += nf;
  return ec_storm_push(&run->storm, run->t, run->s->storm_window, run->storm_events);
}

static void rhs_cb(void *ctx, double t, const double *y, double *out) {
  Run *run = ctx;
  const double *arg[5] = {&t, y, run->mode, run->p, NULL};
  double *res[2] = {out, NULL};
  call(&run->work, RHS[run->phase], arg, res);
}

static double initial_step(Run *run) {
  double f0[NX > 0 ? NX : 1], f1[NX > 0 ? NX : 1], y[NX > 0 ? NX : 1];
  double h = sc_initial_step(NX, run->t, run->x, run->tev[run->n_tev - 1] - run->t, ORDER, run->s->atol,
                             run->s->rtol, run->s->max_step, run->s->first_step, rhs_cb, run, f0, f1, y);
  if (run->s->first_step <= 0) run->r->stats.function_calls += 2;
  return h;
}

/* The indicators of one accepted step, on its dense output (callbacks of
 * event_core.h).  Generated functions of (t0, h, theta, y0, G, m, p) evaluate
 * the dense output themselves, only the components they need: a bracket
 * iterates on one indicator (IND1), not on all of them and the whole state. */
typedef struct { Run *run; double t, h; const double *y0, *G, *y1; double *S; } StepDense;

static void dense_call(StepDense *D, ca_fun f, double th, double *out) {
  const double *arg[8] = {&D->t, &D->h, &th, D->y0, D->G, D->run->mode, D->run->p, NULL};
  double *res[2] = {out, NULL};
  call(&D->run->work, f, arg, res);
  D->run->r->stats.function_calls++;
}

static void step_all(void *ctx, double th, double *v) {
  StepDense *D = ctx;
  dense_call(D, DIND[D->run->phase], th, v);
}

static double step_one(void *ctx, int idx, double th) {
  StepDense *D = ctx;
  double v;
  dense_call(D, IND1[D->run->phase * (NG + NM) + idx], th, &v);
  return v;
}

/* Sample m of every indicator into column m of S, when detection first needs it.
 * theta = 1 is the step's end y1 itself (as the Python loop's step function
 * samples it), so the guards seen there are those the next step starts from. */
static void step_fill(void *ctx, long long m) {
  StepDense *D = ctx;
  double th = D->run->thetas[m];
  if (th == 1.0) indicators(D->run, D->t + D->h, D->y1, D->run->mode, D->S + m * (NG + NM));
  else step_all(ctx, th, D->S + m * (NG + NM));
}

/* Earliest crossing in the step: returns 1 and sets theta/width if any. */
static int earliest(Run *run, double h, const double *G, const double *y1, double *S, double *theta,
                    double *width) {
  StepDense D = {run, run->t, h, run->x, G, y1, S};
  /* S is (NG + NM) x NS, column-major, filled up to the first crossed sample */
  EcIndicators E = {NG + NM, NG, run->mode, run->s->switch_tol, S, 1, NG + NM, NS, run->thetas,
                    step_one, step_all, &D, step_fill};
  double v[NG + NM + 1];
  EcStop stop;
  int found = ec_earliest(&E, run->s->root_tol / h, h, v, &stop);
  run->r->stats.root_iterations += stop.iters;
  *theta = stop.theta; *width = stop.width;
  return found;
}

static double next_tev(Run *run) { return run->tev[run->tev_idx]; }

static void reach_time_event(Run *run, double tev) {
  run->t = tev;
  run->tev_idx++;
  run->r->stats.time_event_stops++;
  if (tev < run->tev[run->n_tev - 1]) {
    run->phase = ec_phase_at(run->phase_starts, run->n_phases, tev);
    determine_modes(run);
  }
}

static int fire_at_end(Run *run) {
  double g[NG + 1], gw[NG + 1], xw[NX > 0 ? NX : 1];
  int fired[NG + 1], nf = 0, k;
  guards(run, run->t, run->x, g);
  if (run->have_last) {
    dense(run->last_x0, run->last_G, 1.0 + run->s->simultaneity / run->last_h, xw);
    guards(run, run->t + run->s->simultaneity, xw, gw);
  }
  for (k = 0; k < NG; k++)
    if (ec_fires(g[k], run->have_last ? gw[k] : 1.0)) fired[nf++] = k;
  /* a storm in this last jump still reached t_final (as hybrid._finish); out of memory did not */
  int ok = nf ? apply_jump(run, fired, nf, 0.0) : 1;
  return ok < 0 ? ok : 0;
}

static int stop_inside(Run *run, double h, const double *G, double theta, double width) {
  double Gs[NX * ND > 0 ? NX * ND : 1], xs[NX > 0 ? NX : 1], xw[NX > 0 ? NX : 1];
  double g[NG + 1], gw[NG + 1], p = theta;
  int i, k, fired[NG + 1], nf = 0;
  for (k = 0; k < ND; k++) { for (i = 0; i < NX; i++) Gs[k * NX + i] = G[k * NX + i] * p; p *= theta; }
  int rc = record(run, theta * h, Gs);
  if (rc) return rc;
  dense(run->x, G, theta, xs);
  double ts = run->t + theta * h, te = next_tev(run);
  if (ts > te) ts = te;
  double thw = theta + run->s->simultaneity / h; /* may extrapolate by <= the window */
  dense(run->x, G, thw, xw);
  run->t = ts;
  memcpy(run->x, xs, sizeof(double) * NX);
  guards(run, ts, xs, g);
  guards(run, ts + (thw - theta) * h, xw, gw);
  for (k = 0; k < NG; k++) if (ec_fires(g[k], gw[k])) fired[nf++] = k;
  if (width > run->r->stats.max_root_bracket) run->r->stats.max_root_bracket = width;
  if (nf) {
    int ok = apply_jump(run, fired, nf, width);
    if (ok <= 0) return ok; /* 0 storm, < 0 out of memory or over the budget */
  } else {
    run->r->stats.switch_stops++;
  }
  determine_modes(run);
  return 1;
}

/* Streaming output (s->chunk_dt > 0): once the loop has passed the next chunk time
 * t0 + (k + 1) chunk_dt, give the caller what was recorded since the last chunk
 * -- steps, jumps, grid samples, with t_end and x_end of the state now -- by
 * progress(t, 2), then empty the tables (their memory is kept for the next
 * chunk).  Called only between loop passes, so it never touches a step: a
 * chunk boundary is a cut in the output, not a time event, and the steps and
 * events are those of the run without chunks, bit for bit.  Returns the
 * callback's value (non-zero: stop). */
static int flush_chunk(Run *run, progress_cb progress) {
  Result *r = run->r;
  double t0 = run->phase_starts[0], dt = run->s->chunk_dt;
  if (!(dt > 0) || !progress || run->t < t0 + (double)(run->chunk_k + 1) * dt
      || run->t >= run->tev[run->n_tev - 1])
    return 0; /* the rest after the last chunk is the result the loop returns */
  while (run->t >= t0 + (double)(run->chunk_k + 1) * dt) run->chunk_k++;
  r->t_end = run->t;
  memcpy(r->x_end, run->x, sizeof(double) * NX);
  int stop = progress(run->t, 2);
  r->n_steps = r->n_jumps = r->n_fired = r->n_samples = r->n_vals = 0;
  return stop;
}

int etdac_simulate(const double *x0, const double *p, const double *phase_starts, long long n_phases,
                   const double *tev, long long n_tev, const Settings *s, Result *r,
                   progress_cb progress) {
  Run run;
  double y1[NX > 0 ? NX : 1], err[NX * NERR > 0 ? NX * NERR : 1], G[NX * ND > 0 ? NX * ND : 1];
  double S[(NG + NM) * NS > 0 ? (NG + NM) * NS : 1], g[NG + 1];
  int prev_rejected = 0, k;
  long long attempts = 0;
  memset(&run, 0, sizeof(run));
  run.s = s; run.r = r; run.p = p;
  run.t = phase_starts[0];
  memcpy(run.x, x0, sizeof(double) * NX);
  for (k = 0; k < NM; k++) run.mode[k] = 1.0;
  run.tev = tev; run.n_tev = n_tev;
  run.phase_starts = phase_starts; run.n_phases = n_phases;
  run.phase = ec_phase_at(phase_starts, n_phases, run.t);
  /* Python range-checks the settings; C checks again what sizes memory (the same range). */
  if (s->storm_events < 1 || s->storm_events > STORM_EVENTS_MAX || n_tev < 1 || n_phases < 1) {
    r->termination = LOOP_REFUSED; return -1;
  }
  run.storm.cap = s->storm_events + 2;
  run.storm.t = malloc(sizeof(double) * (size_t)run.storm.cap);
  run.storm_events = s->storm_events;
  for (k = 0; k < NS; k++) run.thetas[k] = (double)(k + 1) / NS;
  run.exponent = -1.0 / (ERROR_ORDER + 1);
  int work_failed = run.storm.t == NULL;
  for (k = 0; k < NPH; k++)
    work_failed |= ensure_work(&run.work, STEP_WORK[k]) | ensure_work(&run.work, IND_WORK[k])
                   | ensure_work(&run.work, RATE_WORK[k]) | ensure_work(&run.work, RHS_WORK[k])
                   | ensure_work(&run.work, DIND_WORK[k]) | ensure_work(&run.work, GUARD_WORK[k]);
  for (k = 0; k < NPH * (NG + NM); k++) work_failed |= ensure_work(&run.work, IND1_WORK[k]);
  work_failed |= ensure_work(&run.work, JUMPS_WORK);
  if (work_failed) { free(run.storm.t); free_work(&run.work); r->termination = LOOP_NO_MEMORY; return -1; }

  determine_modes(&run);
  double h = initial_step(&run);
  int term = -1;
  long long passes = 0;
  while (term < 0) {
    if (run.work.failed) break;
    if (progress && ++passes % POLL_EVERY == 0 && (s->halt ? *s->halt != 0 : progress(run.t, 0))) {
      term = LOOP_INTERRUPTED; break;
    }
    if (s->chunk_dt > 0 && flush_chunk(&run, progress)) { term = LOOP_INTERRUPTED; break; }
    while (run.tev_idx < run.n_tev && run.t >= next_tev(&run)) reach_time_event(&run, next_tev(&run));
    if (run.t >= tev[n_tev - 1]) {
      int rc = fire_at_end(&run);
      term = rc == -2 ? LOOP_MEMORY_BUDGET : rc ? LOOP_NO_MEMORY : LOOP_T_FINAL;
      break;
    }
    guards(&run, run.t, run.x, g);
    int fired[NG + 1], nf = 0;
    for (k = 0; k < NG; k++) if (g[k] <= 0.0) fired[nf++] = k;
    if (nf) {
      int ok = apply_jump(&run, fired, nf, 0.0);
      if (ok < 0) { term = ok == -2 ? LOOP_MEMORY_BUDGET : LOOP_NO_MEMORY; break; }
      if (!ok) { term = LOOP_STORM; break; }
      determine_modes(&run);
      continue;
    }
    double te = next_tev(&run);
    h = fmin(fmin(h, s->max_step), te - run.t);
    double tiny = sc_roundoff(run.t);
    if (h <= tiny) {
      if (te - run.t <= tiny) { run.t = te; continue; }
      term = LOOP_UNDERFLOW; break;
    }
    if (++attempts > s->max_steps) { term = LOOP_MAX_STEPS; break; }
    {
      const double *arg[6] = {&run.t, run.x, run.mode, &h, run.p, NULL};
      double *res[4] = {y1, err, G, NULL};
      call(&run.work, STEP[run.phase], arg, res);
    }
    r->stats.function_calls++;
    r->stats.flow_evaluations += N_ALL_STAGES;
    double en = sc_error_norm(NX, run.x, y1, err, ERRNORM_DOP853 && NERR > 1 ? err + NX : NULL, s->atol, s->rtol);
    if (en > 1.0) {
      r->stats.rejected_steps++;
      h *= sc_reject_factor(en, run.exponent);
      prev_rejected = 1;
      continue;
    }
    double factor = sc_accept_factor(en, run.exponent, prev_rejected);
    prev_rejected = 0;
    r->stats.steps++;
    double theta, width;
    int stop = earliest(&run, h, G, y1, S, &theta, &width);
    run.have_last = 0;
    memcpy(run.last_x0, run.x, sizeof(double) * NX);
    if (!stop) {
      int rc = record(&run, h, G);
      if (rc) { term = rc == -2 ? LOOP_MEMORY_BUDGET : LOOP_NO_MEMORY; break; }
      run.t = run.t + h >= te ? te : run.t + h;
      memcpy(run.x, y1, sizeof(double) * NX);
      run.have_last = 1; run.last_h = h; memcpy(run.last_G, G, sizeof(double) * NX * ND);
    } else {
      int ok = stop_inside(&run, h, G, theta, width);
      if (ok < 0) { term = ok == -2 ? LOOP_MEMORY_BUDGET : LOOP_NO_MEMORY; break; }
      if (!ok) { term = LOOP_STORM; break; }
    }
    if (progress && s->progress_every > 0 && r->stats.steps % s->progress_every == 0 && progress(run.t, 1)) {
      term = LOOP_INTERRUPTED; break;
    }
    h *= factor;
  }
  if (run.work.failed) term = LOOP_FUNCTION_FAILED; /* whatever the loop made of the garbage */
  r->termination = term;
  r->t_end = run.t;
  memcpy(r->x_end, run.x, sizeof(double) * NX);
  free(run.storm.t);
  free_work(&run.work);
  return 0;
}

void etdac_free(Result *r) {
  free(r->t0); free(r->h); free(r->y0); free(r->G); free(r->j); free(r->phase); free(r->mode);
  free(r->jt); free(r->jbracket); free(r->jvals);
  free(r->jstart); free(r->jcount); free(r->fired); free(r->jvstart); free(r->jwhere);
  free(r->st); free(r->sj); free(r->sx);
  memset(r, 0, sizeof(*r));
}

long long etdac_result_size(void) { return (long long)sizeof(Result); }
