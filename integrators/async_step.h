/* One agent's integration in the asynchronous kernel (async_dac.c includes it
 * after async_local.h): the DP5 step of agent i's local flow with its error
 * estimate, dense output and indicator samples, the error norm and initial step
 * of step_control.h, and the location of the earliest crossing inside an
 * accepted step by event_core.h (guard f_i, switching functions e_i and the
 * locked eta_i, evaluated on the dense output).  The tableau is data (AModel's
 * tab_*: DP5's, the only one async_dac.py accepts); ND and NSTG are its sizes.
 */
/* ---- dense output -------------------------------------------------------- */
static void dense(const double *y0, const double *G, long long nl, double th, double *out) {
  for (long long c = 0; c < nl; c++) {
    const double *g = G + c * ND;
    double p = th, v = y0[c];
    for (int k = 0; k < ND; k++) { v += g[k] * p; p *= th; }
    out[c] = v;
  }
}

static double dense1(const double *y0, const double *G, long long c, double th) {
  const double *g = G + c * ND;
  double p = th, v = y0[c];
  for (int k = 0; k < ND; k++) { v += g[k] * p; p *= th; }
  return v;
}

/* theta of time t in agent i's current step */
static double theta_of(Sim *S, long long i, double t) {
  return S->h[i] > 0 ? (t - S->t0[i]) / S->h[i] : 0.0;
}

/* ---- one DP5 step: y1, err, G, samples of the indicators ------------------ */
static void step(Sim *S, long long i, double t, double h, double *y1, double *err, double *Gout,
                 double *Smp) {
  /* Smp == NULL: no indicator samples */
  const AModel *M = S->M;
  long long nl = S->nl[i];
  const double *y0 = S->Y0 + S->off[i];
  double *K = S->K, *yi = S->ytmp;
  for (int st = 0; st < NSTG; st++) {
    for (long long c = 0; c < nl; c++) {
      double acc = 0.0;
      for (int jj = 0; jj < st; jj++) {
        double a = M->tab_a[st * NSTG + jj];
        if (a != 0.0) acc += a * K[jj * nl + c];
      }
      yi[c] = y0[c] + h * acc;
    }
    if (st == NSTG - 1) memcpy(y1, yi, sizeof(double) * nl);
    rhs(S, i, t + M->tab_c[st] * h, yi, K + st * nl, NULL);
  }
  for (long long c = 0; c < nl; c++) {
    double e = 0.0;
    for (int st = 0; st < NSTG; st++) e += M->tab_e[st] * K[st * nl + c];
    err[c] = h * e;
    for (int k = 0; k < ND; k++) {
      double g = 0.0;
      for (int st = 0; st < NSTG; st++) g += M->tab_P[st * ND + k] * K[st * nl + c];
      Gout[c * ND + k] = h * g;
    }
  }
  for (long long m = 0; Smp && m < S->ns; m++) {
    double th = S->thetas[m], v[NI];
    if (th == 1.0) memcpy(yi, y1, sizeof(double) * nl);
    else dense(y0, Gout, nl, th, yi);
    indicators(S, i, t + th * h, yi, v);
    for (int k = 0; k < NI; k++) Smp[k * MAXS + m] = v[k];
  }
}

static double error_norm(Sim *S, long long i, const double *y1, const double *err) {
  return sc_error_norm(S->nl[i], S->Y0 + S->off[i], y1, err, NULL, S->s->atol, S->s->rtol);
}

static void rhs_cb(void *ctx, double t, const double *y, double *out) {
  AgentCtx *A = ctx;
  rhs(A->S, A->i, t, y, out, NULL);
}

static double initial_step(Sim *S, long long i) {
  long long nl = S->nl[i];
  AgentCtx A = {S, i};
  double tf = S->M->tev[S->M->n_tev - 1];
  return sc_initial_step(nl, S->t0[i], S->Y0 + S->off[i], tf - S->t0[i], (int)S->M->order, S->s->atol, S->s->rtol,
                         S->s->max_step, S->s->first_step, rhs_cb, &A, S->K, S->K + nl, S->ytmp);
}

/* ---- event location inside agent i's accepted step (event_core.h) -------- */
typedef struct { Sim *S; long long i; double t, h; const double *y0, *G; } AgentStep;

static void step_all(void *ctx, double th, double *v) {
  AgentStep *D = ctx;
  Sim *S = D->S;
  dense(D->y0, D->G, S->nl[D->i], th, S->ytmp2);
  indicators(S, D->i, D->t + th * D->h, S->ytmp2, v);
}

static double step_one(void *ctx, int idx, double th) {
  AgentStep *D = ctx;
  double v[NI];
  if (idx == 0) return dense1(D->y0, D->G, 1, th); /* the guard f_i is the state's component 1 */
  step_all(ctx, th, v);
  return v[idx];
}

static int earliest(Sim *S, long long i, double t, double h, const double *y0, const double *G,
                    const double *Smp, double *theta, double *width, int *which) {
  AgentStep D = {S, i, t, h, y0, G};
  double mode[2] = {S->me[i], S->meta[i]}, v[NI];
  EcIndicators E = {NI, 1, mode, S->s->switch_tol, Smp, MAXS, 1, S->ns, S->thetas, step_one, step_all, &D};
  EcStop stop;
  int found = ec_earliest(&E, S->s->root_tol / h, h, v, &stop);
  S->r->stats.root_iterations += stop.iters;
  *theta = stop.theta; *width = stop.width; *which = stop.idx;
  return found;
}
