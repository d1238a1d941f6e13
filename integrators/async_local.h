/* The per-agent local model of the asynchronous kernel (async_dac.c includes it
 * after defining AModel and Sim): agent i's reference, its locked flow of
 * eqs. (2), (3), (5), (6), (8), (9) over y_i = (z_i, f_i, c_iq.., c_hat_iq..), its
 * indicators (f_i, e_i, locked eta_i), the rates of its switching functions
 * (d eta_i/dt by hand: alpha sum a dq/dt - beta m_e (sum a dc/dt e_i + sum a c de_i/dt)),
 * the mode locking of event_core.h applied to them, and the jump map of a broadcast.
 * Hand-written for speed (no code generation per scenario); tests/test_async_model.py
 * checks every function here against the CasADi closed loop, through
 * etdac_async_local, at random states, modes, parameters and topologies.
 */
/* ---- references ------------------------------------------------------- */
static void ref(const AModel *M, long long i, double t, double *r, double *rd) {
  double v = 0.0, d = 0.0;
  for (long long k = M->roff[i]; k < M->roff[i + 1]; k++) {
    double A = M->rA[k], B = M->rB[k], arg = B * t + M->rP[k];
    switch (M->rkind[k]) {
      case 0: v += A * sin(arg); d += A * B * cos(arg); break;
      case 1: v += A * cos(arg); d -= A * B * sin(arg); break;
      default: v += A; break;
    }
  }
  *r = v;
  if (rd) *rd = d;
}

/* ---- local flow ---------------------------------------------------------- */
typedef struct { double dir, gain, dqdt; } Sums;

/* dy/dt of agent i (locked flow with its modes); optional sums for eta. */
static void rhs(Sim *S, long long i, double t, const double *y, double *out, Sums *sums) {
  const AModel *M = S->M;
  long long q0 = M->poff[i], D = M->poff[i + 1] - q0;
  const unsigned char *act = M->active + S->phase * M->npair;
  double mu = M->mu1 * exp(-M->mu2 * t);
  double xhi = S->xh[i], u = 0.0, dir = 0.0, gain = 0.0, dqdt = 0.0;
  for (long long d = 0; d < D; d++) {
    long long q = q0 + d;
    double c = y[2 + d], ch = y[2 + D + d], qq = 0.0;
    if (act[q]) {
      double dd = xhi - S->xh[M->nb[q]], w = fabs(dd) + mu;
      qq = dd * dd / w;
      u -= c * dd / w;
      dir += qq;
      gain += c;
      dqdt += qq / w * (M->mu2 * mu); /* d/dt of dd^2/(|dd| + mu) = dd^2/w^2 * mu2 mu */
    }
    out[2 + d] = qq - M->sigma[q] * (c - ch);
    out[2 + D + d] = M->nu[q] * (c - ch);
  }
  double r;
  ref(M, i, t, &r, NULL);
  double e = xhi - (y[0] + r);
  double eta = M->alpha[i] * dir - M->beta[i] * gain * S->me[i] * e;
  out[0] = -M->gamma * y[0] + u;
  out[1] = (1.0 - S->meta[i]) / 2.0 * eta - M->delta[i];
  S->r->stats.flow_evaluations++;
  if (sums) { sums->dir = dir; sums->gain = gain; sums->dqdt = dqdt; }
}

/* Indicators (f_i, e_i, eta_i locked) of agent i at (t, y). */
static void indicators(Sim *S, long long i, double t, const double *y, double *v) {
  const AModel *M = S->M;
  long long q0 = M->poff[i], D = M->poff[i + 1] - q0;
  const unsigned char *act = M->active + S->phase * M->npair;
  double mu = M->mu1 * exp(-M->mu2 * t), xhi = S->xh[i], dir = 0.0, gain = 0.0, r;
  for (long long d = 0; d < D; d++) {
    long long q = q0 + d;
    if (act[q]) {
      double dd = xhi - S->xh[M->nb[q]];
      dir += dd * dd / (fabs(dd) + mu);
      gain += y[2 + d];
    }
  }
  ref(M, i, t, &r, NULL);
  double e = xhi - (y[0] + r);
  v[0] = y[1];
  v[1] = e;
  v[2] = M->alpha[i] * dir - M->beta[i] * gain * S->me[i] * e;
  S->r->stats.function_calls++;
}

/* Agent i's switching functions (e_i, eta_i) and their rates at mode m (callback of ec_lock_modes). */
typedef struct { Sim *S; long long i; } AgentCtx;

static void mode_eval(void *ctx, const double *m, double *sw, double *rate) {
  AgentCtx *A = ctx;
  Sim *S = A->S;
  long long i = A->i;
  const AModel *M = S->M;
  long long nl = S->nl[i], D = (nl - 2) / 2;
  const double *y = S->Y0 + S->off[i];
  double t = S->t0[i], *dy = S->ytmp2, v[NI], rd, r;
  Sums sm;
  S->me[i] = m[0]; S->meta[i] = m[1];
  indicators(S, i, t, y, v);
  rhs(S, i, t, y, dy, &sm);
  ref(M, i, t, &r, &rd);
  double e = v[1], edot = -dy[0] - rd, cdot = 0.0;
  const unsigned char *act = M->active + S->phase * M->npair;
  for (long long d = 0; d < D; d++) if (act[M->poff[i] + d]) cdot += dy[2 + d];
  sw[0] = v[1]; sw[1] = v[2];
  rate[0] = edot;
  rate[1] = M->alpha[i] * sm.dqdt - M->beta[i] * S->me[i] * (cdot * e + sm.gain * edot);
}

/* Lock agent i's modes at (t0, Y0) (event_core.h's rule). */
static void determine_modes(Sim *S, long long i) {
  AgentCtx A = {S, i};
  double mode[2] = {S->me[i], S->meta[i]}, sw[2], rate[2], trial[2];
  ec_lock_modes(2, S->s->switch_tol, mode, mode_eval, &A, sw, rate, trial);
  S->me[i] = mode[0]; S->meta[i] = mode[1];
}

/* The jump map of agent a at T (eqs. (5), (7)): x_hat_a <- z_a + r_a(T), f_a <- fbar_a. */
static void jump_agent(Sim *S, long long a, double T) {
  double ra;
  ref(S->M, a, T, &ra, NULL);
  S->xh[a] = S->Y0[S->off[a]] + ra;
  S->Y0[S->off[a] + 1] = S->M->fbar[a];
}

/* Agent i's local model at (t, y) in phase ph, given every agent's x_hat and agent i's
 * modes (m_e, m_eta): the flow dy (2 + 2 deg_i entries, locked form), the indicators
 * (f_i, e_i, eta_i locked), the rates of (e_i, eta_i) along the flow, and the jump
 * (x_hat_i, f_i after it).  The functions the kernel integrates, exported so that the
 * tests compare each with the CasADi closed loop.  Returns 0, or -1 without memory. */
int etdac_async_local(const AModel *M, long long ph, long long i, double t, const double *y, const double *xh,
                      const double *mode, double *dy, double *ind, double *rate, double *jump) {
  Sim S;
  AResult r;
  long long n = M->n, nl = 2 + 2 * (M->poff[i + 1] - M->poff[i]);
  int status = -1;
  memset(&S, 0, sizeof(S));
  memset(&r, 0, sizeof(r));
  S.M = M; S.r = &r; S.n = n; S.phase = ph;
  S.off = calloc(n, sizeof(long long)); S.nl = calloc(n, sizeof(long long));
  S.t0 = calloc(n, sizeof(double)); S.me = calloc(n, sizeof(double)); S.meta = calloc(n, sizeof(double));
  S.xh = malloc(sizeof(double) * n); S.Y0 = malloc(sizeof(double) * nl); S.ytmp2 = malloc(sizeof(double) * nl);
  if (S.off && S.nl && S.t0 && S.me && S.meta && S.xh && S.Y0 && S.ytmp2) {
    double sw[2];
    AgentCtx A = {&S, i};
    memcpy(S.xh, xh, sizeof(double) * n);
    memcpy(S.Y0, y, sizeof(double) * nl);
    S.nl[i] = nl; S.t0[i] = t; S.me[i] = mode[0]; S.meta[i] = mode[1];
    rhs(&S, i, t, S.Y0, dy, NULL);
    indicators(&S, i, t, S.Y0, ind);
    mode_eval(&A, mode, sw, rate);
    jump_agent(&S, i, t);
    jump[0] = S.xh[i]; jump[1] = S.Y0[1];
    status = 0;
  }
  free(S.off); free(S.nl); free(S.t0); free(S.me); free(S.meta); free(S.xh); free(S.Y0); free(S.ytmp2);
  return status;
}
