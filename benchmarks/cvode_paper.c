/* The peer of issue 13: SUNDIALS CVODE with root finding on the paper's closed
 * loop, the model in C, restarted at every event -- the program a control
 * engineer could write instead of using etdac.
 *
 * Built and timed by benchmarks/bench_cvode.py, which writes beside this file
 *   cvode_model.c  CasADi-generated C of the same expressions etdac simulates:
 *                  flow_<k>(t, x) -> dx/dt, the true flow map of topology phase k
 *                  (ClosedLoop.flows: |e_i| and min(eta_i, 0) as written, so the
 *                  steps cross the kinks under error control, as in
 *                  etdac.integrators.baselines), and jumps(t, x) -> (NX x NA),
 *                  column i the state after agent i's broadcast (HybridSystem.jumps);
 *   cvode_model.h  NX, NA, NPH, F0 (index of f_1), the phase starts PH[], the
 *                  initial state X0[] of the scenario, the generated functions'
 *                  declarations, FLOW_TABLE and their work sizes SZ_IW, SZ_W.
 *
 * Events: the guards g_i = f_i, roots found by CVODE (direction -1).  At a root
 * every agent whose guard fired, or lies within `simultaneity` seconds of zero
 * at its current slope, broadcasts (ascending order, as the Python baselines);
 * the state jumps and CVODE is re-initialised there (CVodeReInit), as it must be
 * after a discontinuity.  Phase starts are stop times.
 *
 * usage: cvode_paper T_FINAL RTOL ATOL adams|bdf newton|fixedpoint EVENTS.csv
 * prints one JSON line: loop wall and CPU time [s] (integration and events,
 * not the start-up), right-hand-side evaluations (the difference-quotient Jacobians'
 * included; CVODE's own counters restart with every re-initialisation),
 * restarts, jumps.
 *
 * The SUNDIALS declarations below are written here because the scikit-sundae
 * wheel (the benchmark's optional `bench` extra) ships the SUNDIALS 7.9 shared
 * libraries but not their headers.  They follow the SUNDIALS 7 API as
 * scikit-sundae's own Cython declarations give it (sksundae/c_*.pxd;
 * c_config.pxi: sunrealtype double, sunindextype int); the script compiles
 * against exactly those libraries.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>
#include <time.h>

typedef int (*ca_fun)(const double **arg, double **res, long long *iw, double *w, int mem);
#include "cvode_model.h"

typedef double sunrealtype;
typedef int sunindextype;
typedef int SUNComm;
typedef struct _SUNContext *SUNContext;
typedef struct _generic_N_Vector *N_Vector;
typedef struct _generic_SUNMatrix *SUNMatrix;
typedef struct _generic_SUNLinearSolver *SUNLinearSolver;
typedef struct _generic_SUNNonlinearSolver *SUNNonlinearSolver;
typedef int (*CVRhsFn)(sunrealtype t, N_Vector y, N_Vector ydot, void *user_data);
typedef int (*CVRootFn)(sunrealtype t, N_Vector y, sunrealtype *gout, void *user_data);

#define SUN_COMM_NULL 0
#define CV_ADAMS 1
#define CV_BDF 2
#define CV_NORMAL 1
#define CV_SUCCESS 0
#define CV_TSTOP_RETURN 1
#define CV_ROOT_RETURN 2

int SUNContext_Create(SUNComm comm, SUNContext *ctx);
int SUNContext_Free(SUNContext *ctx);
N_Vector N_VNew_Serial(sunindextype length, SUNContext ctx);
sunindextype N_VGetLength(N_Vector v);
sunrealtype *N_VGetArrayPointer(N_Vector v);
void N_VDestroy(N_Vector v);
SUNMatrix SUNDenseMatrix(sunindextype M, sunindextype N, SUNContext ctx);
void SUNMatDestroy(SUNMatrix A);
SUNLinearSolver SUNLinSol_Dense(N_Vector y, SUNMatrix A, SUNContext ctx);
int SUNLinSolFree(SUNLinearSolver S);
SUNNonlinearSolver SUNNonlinSol_FixedPoint(N_Vector y, int m, SUNContext ctx);
int SUNNonlinSolFree(SUNNonlinearSolver NLS);
void *CVodeCreate(int lmm, SUNContext ctx);
int CVodeInit(void *mem, CVRhsFn f, sunrealtype t0, N_Vector y0);
int CVodeReInit(void *mem, sunrealtype t0, N_Vector y0);
int CVodeSStolerances(void *mem, sunrealtype reltol, sunrealtype abstol);
int CVodeSetUserData(void *mem, void *user_data);
int CVodeSetMaxNumSteps(void *mem, long int mxsteps);
int CVodeSetStopTime(void *mem, sunrealtype tstop);
int CVodeRootInit(void *mem, int nrtfn, CVRootFn g);
int CVodeSetRootDirection(void *mem, int *rootdir);
int CVodeSetLinearSolver(void *mem, SUNLinearSolver LS, SUNMatrix A);
int CVodeSetNonlinearSolver(void *mem, SUNNonlinearSolver NLS);
int CVode(void *mem, sunrealtype tout, N_Vector yout, sunrealtype *tret, int itask);
int CVodeGetRootInfo(void *mem, int *rootsfound);
void CVodeFree(void **cvode_mem);

/* cvode_model.c (CasADi, casadi_real = double, casadi_int = long long), declared in cvode_model.h */
static ca_fun FLOW[NPH] = FLOW_TABLE;
static long long IW[SZ_IW + 1];
static double W[SZ_W + 1];

typedef struct { int phase; long long nfev; } User;

static void flow(int phase, double t, const double *x, double *dx) {
  const double *arg[2] = {&t, x};
  double *res[1] = {dx};
  FLOW[phase](arg, res, IW, W, 0);
}

static int rhs(sunrealtype t, N_Vector y, N_Vector ydot, void *data) {
  User *u = data;
  u->nfev++;
  flow(u->phase, t, N_VGetArrayPointer(y), N_VGetArrayPointer(ydot));
  return 0;
}

static int guards(sunrealtype t, N_Vector y, sunrealtype *g, void *data) {
  (void)t; (void)data;
  const double *x = N_VGetArrayPointer(y);
  for (int i = 0; i < NA; i++) g[i] = x[F0 + i];
  return 0;
}

static double clock_s(clockid_t which) {
  struct timespec ts;
  clock_gettime(which, &ts);
  return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

static int fail(const char *what) {
  fprintf(stderr, "cvode_paper: %s\n", what);
  return 2;
}

int main(int argc, char **argv) {
  if (argc != 7) return fail("usage: cvode_paper T_FINAL RTOL ATOL adams|bdf newton|fixedpoint EVENTS.csv");
  char *end;
  double tf = strtod(argv[1], &end);
  if (*end || !(tf > PH[0] && tf <= 1e6)) return fail("T_FINAL must be a number above the start, at most 1e6 s");
  double rtol = strtod(argv[2], &end);
  if (*end || !(rtol > 0 && rtol < 1)) return fail("RTOL must be in (0, 1)");
  double atol = strtod(argv[3], &end);
  if (*end || !(atol > 0 && atol < 1)) return fail("ATOL must be in (0, 1)");
  int lmm = !strcmp(argv[4], "adams") ? CV_ADAMS : !strcmp(argv[4], "bdf") ? CV_BDF : 0;
  int fixed = !strcmp(argv[5], "fixedpoint"), newton = !strcmp(argv[5], "newton");
  if (!lmm || !(fixed || newton)) return fail("method must be adams or bdf, iteration newton or fixedpoint");
  const double simultaneity = 1e-12; /* SolverSettings.simultaneity, the baselines' window */

  SUNContext ctx;
  if (SUNContext_Create(SUN_COMM_NULL, &ctx)) return fail("SUNContext_Create failed");
  N_Vector y = N_VNew_Serial(NX, ctx);
  if (!y || N_VGetLength(y) != NX) return fail("N_VNew_Serial failed (sunindextype mismatch?)");
  double *x = N_VGetArrayPointer(y);
  memcpy(x, X0, sizeof(double) * NX);
  User u = {0, 0};
  void *mem = CVodeCreate(lmm, ctx);
  SUNMatrix A = NULL;
  SUNLinearSolver LS = NULL;
  SUNNonlinearSolver NLS = NULL;
  int dir[NA];
  for (int i = 0; i < NA; i++) dir[i] = -1;
  if (!mem || CVodeInit(mem, rhs, PH[0], y) || CVodeSStolerances(mem, rtol, atol) || CVodeSetUserData(mem, &u)
      || CVodeSetMaxNumSteps(mem, 1000000) || CVodeRootInit(mem, NA, guards) || CVodeSetRootDirection(mem, dir))
    return fail("CVODE set-up failed");
  if (newton) {  /* the scikit-sundae default: dense direct solver, difference-quotient Jacobian */
    A = SUNDenseMatrix(NX, NX, ctx);
    LS = SUNLinSol_Dense(y, A, ctx);
    if (!A || !LS || CVodeSetLinearSolver(mem, LS, A)) return fail("dense linear solver set-up failed");
  } else {       /* functional iteration, the textbook choice for a non-stiff Adams method */
    NLS = SUNNonlinSol_FixedPoint(y, 0, ctx);
    if (!NLS || CVodeSetNonlinearSolver(mem, NLS)) return fail("fixed-point solver set-up failed");
  }
  FILE *ev = fopen(argv[6], "w");
  if (!ev) return fail("cannot write the events file");
  fprintf(ev, "agent,time\n");

  static double J[NX * NA];
  double dx[NX];
  int roots[NA];
  long long n_jumps = 0, restarts = 1;
  double t = PH[0], w0 = clock_s(CLOCK_MONOTONIC), c0 = clock_s(CLOCK_PROCESS_CPUTIME_ID);
  for (int phase = 0; phase < NPH && t < tf; phase++) {
    double tb = phase + 1 < NPH && PH[phase + 1] < tf ? PH[phase + 1] : tf;
    if (PH[phase] >= tf) break;
    u.phase = phase;
    if (phase > 0) { CVodeReInit(mem, t, y); restarts++; }
    CVodeSetStopTime(mem, tb);
    while (t < tb) {
      double tret;
      int flag = CVode(mem, tb, y, &tret, CV_NORMAL);
      if (flag < 0) { fprintf(stderr, "cvode_paper: CVode failed (%d) at t = %.17g\n", flag, t); return 1; }
      t = tret;
      if (flag != CV_ROOT_RETURN) { t = tb; break; }
      CVodeGetRootInfo(mem, roots);
      flow(phase, t, x, dx);
      int fired[NA], nf = 0;
      for (int i = 0; i < NA; i++)
        if (roots[i] != 0 || x[F0 + i] <= simultaneity * fabs(dx[F0 + i])) fired[nf++] = i;
      for (int q = 0; q < nf; q++) {
        const double *arg[2] = {&t, x};
        double *res[1] = {J};
        jumps(arg, res, IW, W, 0);
        memcpy(x, J + (long long)fired[q] * NX, sizeof(double) * NX);
        fprintf(ev, "%d,%.17g\n", fired[q] + 1, t);
      }
      n_jumps++;
      CVodeReInit(mem, t, y);
      CVodeSetStopTime(mem, tb);
      restarts++;
    }
  }
  double wall = clock_s(CLOCK_MONOTONIC) - w0, cpu = clock_s(CLOCK_PROCESS_CPUTIME_ID) - c0;
  if (fclose(ev)) return fail("writing the events file failed");
  printf("{\"loop_wall\": %.6f, \"loop_cpu\": %.6f, \"nfev\": %lld, \"restarts\": %lld, \"jumps\": %lld, "
         "\"t_end\": %.17g}\n", wall, cpu, u.nfev, restarts, n_jumps, t);
  CVodeFree(&mem);
  if (LS) SUNLinSolFree(LS);
  if (A) SUNMatDestroy(A);
  if (NLS) SUNNonlinSolFree(NLS);
  N_VDestroy(y);
  SUNContext_Free(&ctx);
  return 0;
}
