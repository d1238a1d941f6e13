/* Asynchronous, event-driven integrator of the closed loop of eqs. (1)-(9).
 *
 * Between events x_hat is constant, so the closed loop splits into n local
 * ODEs: agent i owns y_i = (z_i, f_i, c_iq.., c_hat_iq..) over its directed
 * pairs (i, j_q), and dy_i/dt depends only on t, y_i, x_hat_i and the x_hat_j
 * of its active neighbours (eqs. (2), (3), (5), (6), (8), (9)).  Each agent
 * takes its own adaptive DP5 steps with dense output; an indexed min-heap
 * holds every agent's next action (a located guard crossing, a located mode
 * switch, or the end of its current step).  A broadcast of agent k at time T
 * restarts only k and its active neighbours from their dense output at T.
 *
 * The event semantics are those of etdac.integrators.hybrid (and of
 * native_loop.c), applied per agent, and they are not written here: the
 * step-size control, error norm and initial step come from step_control.h,
 * the detection on the dense output, bracketing, re-check, mode locking,
 * simultaneity and storm rules from event_core.h -- the same code the global
 * C loop runs.  What is specific to the kernel is the per-agent model
 * (async_local.h: the local flow of eqs. (2)-(9) and its indicators f_i, e_i,
 * eta_i in the locked forms m e_i and (1 - m)/2 eta_i), one agent's step and
 * event location (async_step.h), the heap of next actions (async_heap.h), the
 * result tables (async_record.h) and, here, the restarts and the main loop.
 *
 * The kernel is generic (no code generation): the model is given as arrays,
 * the references as sums of A sin(B t + P), A cos(B t + P) and constants.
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

#define ND 4      /* dense-output degree of DP5 */
#define NSTG 7    /* DP5 stages incl. FSAL */
#define NI 3      /* indicators per agent: guard f_i, e_i, eta_i (locked) */
#define MAXS 64   /* max samples per step */

enum { K_GUARD = 0, K_SWITCH = 1, K_STEP = 2, K_PARK = 3 };

typedef struct {
  double rtol, atol, root_tol, simultaneity, switch_tol, max_step, first_step;
  long long max_steps;
  double storm_window;
  long long storm_events;
  long long n_samples;
  long long record_states;
  long long restart_step; /* restart neighbours from a fresh RK step to T, not the dense output */
  long long restart_h;    /* a truncated step does not grow the next step */
  double sample_dt;       /* > 0: also record every agent's state on the grid k * sample_dt */
  double max_memory;      /* bytes the result buffers may take (the memory budget) */
} ASettings;

typedef struct {
  long long n, nph, npair, n_tev;
  const double *phase_start; /* nph */
  const double *tev;         /* n_tev, t_final last */
  const long long *poff;     /* n + 1: owned pairs of agent i are poff[i] .. poff[i+1]-1 */
  const double *alpha, *beta, *delta, *fbar; /* n */
  double gamma, mu1, mu2;
  const long long *nb;       /* npair: neighbour of owned pair q */
  const long long *gpair;    /* npair: index of the pair in StateLayout.pairs */
  const double *sigma, *nu;  /* npair */
  const unsigned char *active; /* nph * npair */
  const long long *roff;     /* n + 1: reference terms of agent i */
  const long long *rkind;    /* 0: A sin(B t + P), 1: A cos(B t + P), 2: constant A */
  const double *rA, *rB, *rP;
  const double *z0, *c0, *ch0, *xh0; /* n, npair, npair, n */
  long long gx_c, gx_ch, gx_f, gx_xh, gx_size; /* StateLayout offsets */
  const double *tab_a, *tab_c, *tab_e, *tab_P; /* DP5: 7x7, 7, 7, 7x4 (row-major) */
  long long order, error_order; /* of the pair and of its error estimate (DP5: 5, 4) */
} AModel;

typedef struct {
  long long steps, rejected_steps, flow_evaluations, function_calls, jumps, guard_firings,
      switch_stops, time_event_stops, root_iterations, restarts;
  double max_root_bracket;
} AStats;

typedef struct {
  long long n_jumps, cap_jumps, n_fired, cap_fired;
  double *jt, *jbracket, *jf, *jxh; /* record_states: f_i and x_hat_i after the jump, per firing (what changed) */
  long long *jstart, *jcount, *fired;
  double t_end;
  double *x_end; /* caller's buffer of gx_size */
  int termination; /* a LOOP_* code of loop_codes.h */
  AStats stats;
  /* grid samples (sample_dt > 0): time, jumps so far, state in StateLayout order */
  long long n_samples, cap_samples;
  double *st, *sx;
  long long *sj;
} AResult;

typedef struct {
  const AModel *M;
  const ASettings *s;
  AResult *r;
  long long n, phase, tev_idx, attempts;
  long long *off, *nl;       /* state offset / size per agent */
  double *Y0, *Y1, *G;       /* step start, step end, dense coefficients (per component ND) */
  double *t0, *h, *hnext;    /* current step [t0, t0 + h], next proposal */
  double *me, *meta, *xh;
  double *key, *ath, *bw;    /* action time, its theta in the step, its root bracket */
  int *kind;
  unsigned char *prevrej, *full; /* last attempt rejected / current step not truncated */
  long long *heap, *pos;
  long long *stamp; long long stamp_now;
  long long *list, *cand;
  EcStorm storm;
  double thetas[MAXS];
  long long ns;
  double *K, *ytmp, *ytmp2, *err, *Gtmp; /* scratch */
  double exponent;
  int term;
  long long next_sample; /* index k of the next grid time k * sample_dt */
  double mem_jumps, mem_fired, mem_samples; /* bytes of the result tables, against s->max_memory */
} Sim;

#include "async_local.h"

#include "async_step.h"

#include "async_heap.h"

/* ---- attempt a step for agent i from (t0, Y0); sets its action ---------- */
static void attempt(Sim *S, long long i) {
  const ASettings *s = S->s;
  long long nl = S->nl[i], o = S->off[i];
  double te = S->M->tev[S->tev_idx], t = S->t0[i], h = S->hnext[i];
  double Smp[NI * MAXS];
  double *y1 = S->Y1 + o, *G = S->G + o * ND, *err = S->err;
  for (;;) {
    h = fmin(fmin(h, s->max_step), te - t);
    double tiny = sc_roundoff(t);
    if (h <= tiny) {
      if (te - t <= tiny) { /* within round-off of a time event: park there */
        S->h[i] = 0.0;
        memcpy(y1, S->Y0 + o, sizeof(double) * nl);
        memset(G, 0, sizeof(double) * nl * ND);
        S->key[i] = te; S->kind[i] = K_PARK; S->full[i] = 0;
        return;
      }
      S->term = LOOP_UNDERFLOW; S->key[i] = t; S->kind[i] = K_PARK;
      return;
    }
    if (++S->attempts > s->max_steps) { S->term = LOOP_MAX_STEPS; S->key[i] = t; S->kind[i] = K_PARK; return; }
    step(S, i, t, h, y1, err, G, Smp);
    double en = error_norm(S, i, y1, err);
    if (en > 1.0) {
      S->r->stats.rejected_steps++;
      h *= sc_reject_factor(en, S->exponent);
      S->prevrej[i] = 1;
      continue;
    }
    double factor = sc_accept_factor(en, S->exponent, S->prevrej[i]);
    S->prevrej[i] = 0;
    S->r->stats.steps++;
    S->h[i] = h;
    S->hnext[i] = h * factor;
    double theta, width;
    int which;
    if (earliest(S, i, t, h, S->Y0 + o, G, Smp, &theta, &width, &which)) {
      double ts = t + theta * h;
      S->key[i] = ts > te ? te : ts;
      S->kind[i] = which == 0 ? K_GUARD : K_SWITCH;
      S->ath[i] = theta; S->bw[i] = width;
      S->full[i] = 0;
    } else if (t + h >= te) {
      S->key[i] = te; S->kind[i] = K_PARK; S->ath[i] = 1.0; S->full[i] = 1;
    } else {
      S->key[i] = t + h; S->kind[i] = K_STEP; S->ath[i] = 1.0; S->full[i] = 1;
    }
    return;
  }
}

/* State of agent i at T (theta given or < 0 to compute) into out. */
static void state_at(Sim *S, long long i, double T, double th, double *out) {
  long long nl = S->nl[i], o = S->off[i];
  if (th < 0) th = theta_of(S, i, T);
  if (th == 0.0) memcpy(out, S->Y0 + o, sizeof(double) * nl);
  else dense(S->Y0 + o, S->G + o * ND, nl, th, out);
}

static void export_state(Sim *S, double T, double *gx, const long long *which, long long nwhich) {
  /* every agent's state at T in StateLayout order; x_hat from S->xh */
  const AModel *M = S->M;
  for (long long i = 0; i < S->n; i++) {
    long long nl = S->nl[i], D = (nl - 2) / 2, q0 = M->poff[i];
    double th = -1.0;
    for (long long w = 0; w < nwhich; w++) if (which[w] == i) th = S->ath[i];
    state_at(S, i, T, th, S->ytmp);
    gx[i] = S->ytmp[0];
    gx[M->gx_f + i] = S->ytmp[1];
    gx[M->gx_xh + i] = S->xh[i];
    for (long long d = 0; d < D; d++) {
      gx[M->gx_c + M->gpair[q0 + d]] = S->ytmp[2 + d];
      gx[M->gx_ch + M->gpair[q0 + d]] = S->ytmp[2 + D + d];
    }
  }
}

#include "async_record.h"

/* Fire ``fired`` (sorted, nf) at T; ``src`` (or -1) is the agent whose stop
 * it is, evaluated at its own theta.  Restarts the fired agents and their
 * active neighbours.  Returns 0 on a storm, -1 on no memory, 1 otherwise. */
static int fire(Sim *S, long long *fired, long long nf, double T, double bracket_w, long long src) {
  const AModel *M = S->M;
  AResult *r = S->r;
  long long n = r->n_jumps;
  int rc = reserve_jump(S, nf);
  if (rc) return rc;
  /* the affected set: fired agents and their active neighbours */
  const unsigned char *act = M->active + S->phase * M->npair;
  long long na = 0;
  long long *aff = S->cand;
  S->stamp_now++;
  for (long long q = 0; q < nf; q++) {
    long long a = fired[q];
    if (S->stamp[a] != S->stamp_now) { S->stamp[a] = S->stamp_now; aff[na++] = a; }
    for (long long p = M->poff[a]; p < M->poff[a + 1]; p++) {
      long long b = M->nb[p];
      if (act[p] && S->stamp[b] != S->stamp_now) { S->stamp[b] = S->stamp_now; aff[na++] = b; }
    }
  }
  /* states at T (before the jump): a fired agent from the dense output its
   * crossing was located on, a neighbour by a fresh step to T (or dense) */
  for (long long q = 0; q < na; q++) {
    long long a = aff[q], o = S->off[a];
    int is_fired = 0;
    for (long long w = 0; w < nf; w++) if (fired[w] == a) is_fired = 1;
    if (!is_fired && S->s->restart_step && S->h[a] > 0 && T > S->t0[a] && T < S->t0[a] + S->h[a]) {
      step(S, a, S->t0[a], T - S->t0[a], S->ytmp, S->err, S->Gtmp, NULL);
      S->r->stats.function_calls++;
    } else {
      state_at(S, a, T, a == src ? S->ath[a] : -1.0, S->ytmp);
    }
    memcpy(S->Y0 + o, S->ytmp, sizeof(double) * S->nl[a]);
    S->t0[a] = T;
    S->full[a] = 0;
    if (S->s->restart_h && S->h[a] > 0 && S->hnext[a] > S->h[a]) S->hnext[a] = S->h[a];
    r->stats.restarts++;
  }
  /* everyone at T, the restarted agents from the states just set */
  for (long long q = 0; q < nf; q++) {
    jump_agent(S, fired[q], T);
    r->stats.function_calls++;
  }
  r->jt[n] = T;
  r->jbracket[n] = bracket_w;
  r->jstart[n] = r->n_fired;
  r->jcount[n] = nf;
  for (long long q = 0; q < nf; q++) r->fired[r->n_fired + q] = fired[q];
  r->n_fired += nf;
  r->n_jumps = n + 1;
  r->stats.jumps++;
  r->stats.guard_firings += nf;
  /* everyone else is at T too in the exported state, and unchanged */
  if (S->s->record_states) {  /* what the jump changed: O(1) per firing, not an O(n) state export */
    for (long long q = 0; q < nf; q++) {
      long long a = fired[q], w = r->n_fired - nf + q;
      r->jxh[w] = S->xh[a];
      r->jf[w] = M->fbar[a];
    }
  }
  int ok = ec_storm_push(&S->storm, T, S->s->storm_window, S->s->storm_events);
  for (long long q = 0; q < na; q++) {
    long long a = aff[q];
    determine_modes(S, a);
    attempt(S, a);
    heap_update(S, a);
  }
  return ok ? 1 : 0;
}

/* A guard or switch stop of agent k at key[k]. */
static int stop(Sim *S, long long k) {
  const ASettings *s = S->s;
  double T = S->key[k], sim = s->simultaneity;
  if (S->bw[k] > S->r->stats.max_root_bracket) S->r->stats.max_root_bracket = S->bw[k];
  /* guards <= 0 at T or at T + simultaneity (extrapolating the current step) */
  long long nc = heap_collect(S, T + sim + 4 * s->root_tol, S->cand + S->n);
  long long *cand = S->cand + S->n, *fired = S->cand + 2 * S->n, nf = 0;
  for (long long q = 0; q < nc; q++) {
    long long a = cand[q];
    double th = a == k ? S->ath[a] : theta_of(S, a, T);
    double *y0 = S->Y0 + S->off[a], *G = S->G + S->off[a] * ND;
    double g = th == 0.0 ? y0[1] : dense1(y0, G, 1, th);
    double gw = S->h[a] > 0 ? dense1(y0, G, 1, th + sim / S->h[a]) : g;
    if (ec_fires(g, gw)) fired[nf++] = a;
  }
  if (nf == 0) {
    /* a mode switch of agent k only */
    long long o = S->off[k];
    state_at(S, k, T, S->ath[k], S->ytmp);
    memcpy(S->Y0 + o, S->ytmp, sizeof(double) * S->nl[k]);
    S->t0[k] = T;
    S->full[k] = 0;
    if (S->s->restart_h && S->h[k] > 0 && S->hnext[k] > S->h[k]) S->hnext[k] = S->h[k];
    S->r->stats.switch_stops++;
    determine_modes(S, k);
    attempt(S, k);
    heap_update(S, k);
    return 1;
  }
  qsort(fired, nf, sizeof(long long), cmp_ll);
  return fire(S, fired, nf, T, S->bw[k], k);
}

/* Every agent is parked at the time event te = tev[tev_idx]. */
static int time_event(Sim *S) {
  const AModel *M = S->M;
  double te = M->tev[S->tev_idx];
  int last = S->tev_idx == M->n_tev - 1;
  long long *fired = S->cand + 2 * S->n, nf = 0;
  S->r->stats.time_event_stops++;
  for (long long i = 0; i < S->n; i++) {
    long long o = S->off[i];
    double g = S->Y1[o + 1];
    /* at t_final: the guards that reach zero within the window fire too */
    double gw = (last && S->full[i] && S->h[i] > 0)
                    ? dense1(S->Y0 + o, S->G + o * ND, 1, 1.0 + S->s->simultaneity / S->h[i]) : g;
    if (ec_fires(g, gw)) fired[nf++] = i;
    memcpy(S->Y0 + o, S->Y1 + o, sizeof(double) * S->nl[i]);
    S->t0[i] = te;
    S->h[i] = 0.0;
    S->ath[i] = 0.0;
    S->full[i] = 0;
  }
  S->tev_idx++;
  if (last) {
    if (nf) {
      /* apply the final jump without restarting anyone */
      AResult *r = S->r;
      long long n = r->n_jumps;
      int rc = reserve_jump(S, nf);
      if (rc) return rc;
      for (long long q = 0; q < nf; q++) {
        jump_agent(S, fired[q], te);
        r->fired[r->n_fired + q] = fired[q];
        if (S->s->record_states) { r->jxh[r->n_fired + q] = S->xh[fired[q]]; r->jf[r->n_fired + q] = M->fbar[fired[q]]; }
      }
      r->jt[n] = te; r->jbracket[n] = 0.0; r->jstart[n] = r->n_fired; r->jcount[n] = nf;
      r->n_fired += nf; r->n_jumps = n + 1; r->stats.jumps++; r->stats.guard_firings += nf;
    }
    return 2;
  }
  /* a topology switch: new phase, re-lock every mode, fire guards already <= 0 */
  S->phase = ec_phase_at(M->phase_start, M->nph, te);
  for (long long i = 0; i < S->n; i++) determine_modes(S, i);
  nf = 0;
  for (long long i = 0; i < S->n; i++) if (S->Y0[S->off[i] + 1] <= 0.0) fired[nf++] = i;
  int ok = 1;
  if (nf) ok = fire(S, fired, nf, te, 0.0, -1);
  for (long long i = 0; i < S->n; i++) {
    if (S->kind[i] == K_PARK && S->key[i] <= te) attempt(S, i);
  }
  for (long long p = S->n / 2; p >= 0; p--) sift_down(S, p);
  return ok;
}

/* As in native_loop.c: polled every POLL_EVERY events; non-zero stops the run (LOOP_INTERRUPTED). */
typedef int (*poll_cb)(double, int);
#define POLL_EVERY 4096

int etdac_async_simulate(const AModel *M, const ASettings *s, AResult *r, poll_cb poll) {
  Sim S;
  long long n = M->n;
  memset(&S, 0, sizeof(S));
  S.M = M; S.s = s; S.r = r; S.n = n;
  S.ns = s->n_samples < MAXS ? s->n_samples : MAXS;
  for (long long m = 0; m < S.ns; m++) S.thetas[m] = (double)(m + 1) / S.ns;
  S.exponent = -1.0 / (M->error_order + 1);
  if (n < 1 || s->storm_events < 1 || s->storm_events > STORM_EVENTS_MAX) { r->termination = LOOP_REFUSED; return -1; }
  S.off = malloc(sizeof(long long) * (n + 1));
  S.nl = malloc(sizeof(long long) * (n + 1));
  if (!S.off || !S.nl) { free(S.off); free(S.nl); r->termination = LOOP_NO_MEMORY; return -1; }
  long long tot = 0, maxnl = 0;
  for (long long i = 0; i < n; i++) {
    S.off[i] = tot;
    S.nl[i] = 2 + 2 * (M->poff[i + 1] - M->poff[i]);
    tot += S.nl[i];
    if (S.nl[i] > maxnl) maxnl = S.nl[i];
  }
  S.Y0 = malloc(sizeof(double) * (tot + 1));
  S.Y1 = malloc(sizeof(double) * (tot + 1));
  S.G = calloc((size_t)tot * ND + 1, sizeof(double));
  S.t0 = malloc(sizeof(double) * n); S.h = calloc(n, sizeof(double)); S.hnext = malloc(sizeof(double) * n);
  S.me = malloc(sizeof(double) * n); S.meta = malloc(sizeof(double) * n); S.xh = malloc(sizeof(double) * n);
  S.key = malloc(sizeof(double) * n); S.ath = calloc(n, sizeof(double)); S.bw = calloc(n, sizeof(double));
  S.kind = malloc(sizeof(int) * n);
  S.prevrej = calloc(n, 1); S.full = calloc(n, 1);
  S.heap = malloc(sizeof(long long) * n); S.pos = malloc(sizeof(long long) * n);
  S.stamp = calloc(n, sizeof(long long));
  S.list = malloc(sizeof(long long) * (2 * n + 4));
  S.cand = malloc(sizeof(long long) * (3 * n + 4));
  S.K = malloc(sizeof(double) * NSTG * (maxnl + 1));
  S.ytmp = malloc(sizeof(double) * (maxnl + 1));
  S.ytmp2 = malloc(sizeof(double) * (maxnl + 1));
  S.err = malloc(sizeof(double) * (maxnl + 1));
  S.Gtmp = malloc(sizeof(double) * ND * (maxnl + 1));
  S.storm.cap = s->storm_events + 2;
  S.storm.t = malloc(sizeof(double) * S.storm.cap);
  S.term = -1;
  {
    void *all[] = {S.Y0, S.Y1, S.G, S.t0, S.h, S.hnext, S.me, S.meta, S.xh, S.key, S.ath, S.bw, S.kind,
                   S.prevrej, S.full, S.heap, S.pos, S.stamp, S.list, S.cand, S.K, S.ytmp,
                   S.ytmp2, S.err, S.Gtmp, S.storm.t};
    for (size_t q = 0; q < sizeof(all) / sizeof(all[0]); q++)
      if (!all[q]) { r->termination = LOOP_NO_MEMORY; goto cleanup; }
  }
  for (long long i = 0; i < n; i++) {
    long long o = S.off[i], q0 = M->poff[i], D = M->poff[i + 1] - q0;
    S.Y0[o] = M->z0[i];
    S.Y0[o + 1] = M->fbar[i];
    for (long long d = 0; d < D; d++) { S.Y0[o + 2 + d] = M->c0[q0 + d]; S.Y0[o + 2 + D + d] = M->ch0[q0 + d]; }
    S.xh[i] = M->xh0[i];
    S.t0[i] = M->phase_start[0];
    S.me[i] = S.meta[i] = 1.0;
  }
  S.phase = ec_phase_at(M->phase_start, M->nph, S.t0[0]);
  for (long long i = 0; i < n; i++) {
    determine_modes(&S, i);
    S.hnext[i] = initial_step(&S, i);
  }
  for (long long i = 0; i < n; i++) {
    attempt(&S, i);
    S.heap[i] = i; S.pos[i] = i;
  }
  for (long long p = n / 2; p >= 0; p--) sift_down(&S, p);
  int term = S.term >= 0 ? S.term : -1;
  long long passes = 0;
  while (term < 0) {
    long long k = S.heap[0];
    /* kind 1: also a progress report (the time of the next action), every POLL_EVERY actions */
    if (poll && ++passes % POLL_EVERY == 0 && poll(S.key[k], 1)) { term = LOOP_INTERRUPTED; break; }
    int ok = 1;
    int rs = sample_until(&S, S.key[k]);
    if (rs) { term = rs == -2 ? LOOP_MEMORY_BUDGET : LOOP_NO_MEMORY; break; }
    switch (S.kind[k]) {
      case K_PARK:
        ok = time_event(&S);
        if (ok == 2) term = LOOP_T_FINAL;
        break;
      case K_STEP: {
        long long o = S.off[k];
        S.t0[k] = S.key[k];
        memcpy(S.Y0 + o, S.Y1 + o, sizeof(double) * S.nl[k]);
        attempt(&S, k);
        heap_update(&S, k);
        break;
      }
      default:
        ok = stop(&S, k);
        break;
    }
    if (ok < 0) { term = ok == -2 ? LOOP_MEMORY_BUDGET : LOOP_NO_MEMORY; break; }
    if (ok == 0) { term = LOOP_STORM; break; }
    if (S.term >= 0) { term = S.term; break; }
  }
  r->termination = term;
  r->t_end = S.tev_idx > 0 ? M->tev[S.tev_idx - 1] : M->phase_start[0];
  if (term != LOOP_T_FINAL) {
    double tmin = INFINITY;
    for (long long i = 0; i < n; i++) if (S.t0[i] < tmin) tmin = S.t0[i];
    r->t_end = tmin;
    /* every agent at its own t0: x_end is then not one instant; export at t0 */
    for (long long i = 0; i < n; i++) { S.h[i] = 0.0; }
  }
  if (r->x_end) export_state(&S, r->t_end, r->x_end, NULL, 0);
cleanup:
  free(S.off); free(S.nl); free(S.Y0); free(S.Y1); free(S.G); free(S.t0); free(S.h); free(S.hnext);
  free(S.me); free(S.meta); free(S.xh); free(S.key); free(S.ath); free(S.bw); free(S.kind);
  free(S.prevrej); free(S.full); free(S.heap); free(S.pos); free(S.stamp); free(S.list); free(S.cand);
  free(S.K); free(S.ytmp); free(S.ytmp2); free(S.err); free(S.Gtmp); free(S.storm.t);
  return 0;
}

void etdac_async_free(AResult *r) {
  free(r->jt); free(r->jbracket); free(r->jf); free(r->jxh);
  free(r->jstart); free(r->jcount); free(r->fired);
  free(r->st); free(r->sx); free(r->sj);
  r->jt = r->jbracket = r->jf = r->jxh = NULL;
  r->jstart = r->jcount = r->fired = NULL;
  r->st = r->sx = NULL; r->sj = NULL;
  r->n_jumps = r->cap_jumps = r->n_fired = r->cap_fired = 0;
  r->n_samples = r->cap_samples = 0;
}

long long etdac_async_sizes(long long which) {
  switch (which) {
    case 0: return (long long)sizeof(AModel);
    case 1: return (long long)sizeof(ASettings);
    case 2: return (long long)sizeof(AResult);
    default: return -1;
  }
}
