"""Every pointwise check at every sample point, as generated C.

Verification evaluates, at every Gauss-Lobatto node of every step (tens of
millions of points on a long run), the closed loop's outputs, V and its
derivatives along the true flow (:func:`.derivatives.derivatives_function`), the
sums of Appendix A (:mod:`.terms`) and from them every link of eqs.
(16)-(26), of the invariants and of the gains' monotonicity
(:mod:`.proof`, :mod:`.invariants`).  All of it is one CasADi Function per
phase, generated as C (``casadi.CodeGenerator``) with a driver that loops
over the points, writes the few per-point values later stages need
(``x_tilde``, ``e``, V and ``||x_tilde||^2`` per component) and folds each
link's slack into its accumulator row (:mod:`.links`): no per-point array of
a link is ever made.  The library is compiled once per model with
:func:`etdac.integrators.native.build_library` and cached.  Without a C
compiler the same Functions run in CasADi's virtual machine and the links are
reduced by :func:`~.result.summarise` (a test compares the two).
"""

from __future__ import annotations

import ctypes
import os
import tempfile
import threading
from pathlib import Path

import casadi as ca
import numpy as np

from .links import ACC_WIDTH, LinkAccumulator, KernelFunction, kernel_function, empty_rows, merge_rows
from .result import Link, Tolerance, summarise

_D = ctypes.POINTER(ctypes.c_double)

#: Points above which one evaluation runs in two threads (a 1 s segment of the paper run late in a
#: long run: ~35 000 points; below ~10 000 the thread costs more than it saves).
SPLIT_POINTS = 10_000

_CORES = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)

#: Per-point values a phase's flow function exports, with their widths (n agents, m components).
FLOW_EXPORTS = ("xtilde", "e", "V", "xt2")


def phase_functions(cl, k: int) -> tuple[KernelFunction, KernelFunction]:
    """The flow and the jump Function of phase ``k``, ``(t, x, p, theta1, theta2, consts) ->`` row, with
    their links (check id, LinkSpec); ``consts`` holds ``eps_bar`` then ``mu_bar1`` of each component."""
    from .derivatives import DER_NAMES, derivatives_function
    from .invariants import flow_links, monotone_links, state_links
    from .proof import PROOF_STEPS, eq26
    from .terms import component_terms
    ncomp = len(cl.components[k])
    th1, th2 = ca.SX.sym("theta1", ncomp), ca.SX.sym("theta2", ncomp)
    kc = ca.SX.sym("consts", 2 * ncomp)
    out = cl.outputs_expr(k)
    der = dict(zip(DER_NAMES, derivatives_function(cl, k)(cl.t, cl.xs, cl.p, th1, th2)))
    terms = [component_terms(cl, k, m, out, der, th1[m], th2[m], kc[m], kc[ncomp + m]) for m in range(ncomp)]
    specs = [("thm1.flow_inequality", s) for T in terms for s in eq26(T)]
    for cid, (_, _, build) in PROOF_STEPS.items():
        specs += [(cid, s) for T in terms for s in build(T)]
    specs += [("thm1.invariants", s) for s in state_links(cl, der["fdot"], k) + flow_links(cl, k, out, der)]
    specs += [("monotone", s) for s in monotone_links(cl, k, der)]
    ins = [th1, th2, kc]
    flow = kernel_function(f"ck_flow_{k}", cl, ins,
                     [("xtilde", out["xtilde"]), ("e", out["e"]), ("V", der["V"]),
                      ("xt2", ca.vertcat(*[T.sum_xt2 for T in terms]))], specs)
    jump = kernel_function(f"ck_jump_{k}", cl, ins, [("V", der["V"])],
                     [("thm1.invariants", s) for s in state_links(cl, der["fdot"], None)])
    return flow, jump


_REDUCE = r"""
#include <float.h>
#include <math.h>
#include <string.h>
/* Fold one point's links into their accumulator rows (verification/links.py documents the row):
   the worst point is the most negative violating one (a non-finite slack is the worst), else the
   smallest slack; the first in feeding order on ties.  Points are counted by the caller. */
static void etdac_fold(const double *slack, const double *scale, const double *extra, long long L, double t,
                       double j, double br, double rtol, double atol, double *acc) {
  long long l;
  for (l = 0; l < L; l++) {
    double s = slack[l], allowed, *a = acc + l * %(W)d;
    int bad;
    if (s >= 0.0 && s <= DBL_MAX) {  /* finite and >= 0: cannot violate (allowed >= 0), the common case */
      if (s < a[0] && a[6] == 0.0) { a[0] = s; a[1] = rtol * fabs(scale[l]) + atol + extra[l] * br; a[2] = t; a[3] = j; }
      continue;
    }
    allowed = rtol * fabs(scale[l]) + atol + extra[l] * br;
    bad = (s < -allowed) || !isfinite(s);
    if (bad) {
      double key = isfinite(s) ? s : -INFINITY;
      a[4] += 1.0;
      if (a[6] == 0.0 || key < a[7]) { a[6] = 1.0; a[7] = key; a[0] = s; a[1] = allowed; a[2] = t; a[3] = j; }
    } else if (a[6] == 0.0 && s < a[0]) { a[0] = s; a[1] = allowed; a[2] = t; a[3] = j; }
  }
}
""" % {"W": ACC_WIDTH}


def _driver(f: KernelFunction, nx: int) -> str:
    fn, L, E = f.fn, f.n_links, f.n_exp
    return f"""
int etdac_{f.name}(long long n, const double *t, const double *X, const double *jj, const double *br,
                   const double *p, const double *th1, const double *th2, const double *kc, double rtol,
                   double atol, double *exports, double *acc) {{
  const double *arg[{max(fn.sz_arg(), 6)}];
  double *res[{max(fn.sz_res(), 1)}];
  long long iw[{max(fn.sz_iw(), 1)}];
  double w[{max(fn.sz_w(), 1)}];
  double row[{E + 3 * L}];  /* per call: two threads may run the kernel */
  long long i;
  for (i = 0; i < n; i++) {{
    arg[0] = t + i; arg[1] = X + i * {nx}; arg[2] = p; arg[3] = th1; arg[4] = th2; arg[5] = kc;
    res[0] = row;
    if ({f.name}(arg, res, iw, w, 0)) return 1;
    memcpy(exports + i * {max(E, 1)}, row, {E} * sizeof(double));
    etdac_fold(row + {E}, row + {E + L}, row + {E + 2 * L}, {L}, t[i], jj[i], br[i], rtol, atol, acc);
  }}
  for (i = 0; i < {L}; i++) acc[i * {ACC_WIDTH} + 5] += (double)n;
  return 0;
}}
"""


class CheckKernel:
    """The flow and jump Functions of every phase of ``cl``'s structure, compiled or in the VM.

    Parameters, thetas and the components' ``eps_bar``, ``mu_bar1`` are
    arguments, so one kernel serves every scenario of a structure.
    """

    def __init__(self, cl, compiled: bool, build=None) -> None:
        self.nx, self.np = cl.layout.size, cl.p_layout.size
        self.pairs = cl.layout.pairs
        self.fns = [(build or phase_functions)(cl, k) for k in range(len(cl.components))]
        self.lib = self.so_path = None
        if compiled:
            from ..integrators.native import _loop_cflags, build_library, load_library
            with tempfile.TemporaryDirectory() as tmp:
                cg = ca.CodeGenerator("ck.c", {"with_header": False, "casadi_real": "double",
                                               "casadi_int": "long long"})
                for pair in self.fns:
                    for f in pair:
                        cg.add(f.fn)
                cg.generate(tmp + os.sep)
                source = (Path(tmp, "ck.c").read_text() + _REDUCE
                          + "\n".join(_driver(f, self.nx) for pair in self.fns for f in pair))
            # from the checked descriptor, as every cached library (a bare CDLL(path) loaded whatever was there)
            # -O2 as the loop (the kernel runs at every node of every step: 4.8 million points over
            # etdac paper's 300 s long run), without interposition (native.NO_INTERPOSITION): 1.5x faster
            self.so_path = build_library(source, "etdac_checks", _loop_cflags(len(source)))
            self.lib = load_library(self.so_path)
            self.c_fns = {}
            for pair in self.fns:
                for f in pair:
                    cf = getattr(self.lib, f"etdac_{f.name}")
                    cf.restype = ctypes.c_int
                    cf.argtypes = [ctypes.c_longlong, _D, _D, _D, _D, _D, _D, _D, _D, ctypes.c_double,
                                   ctypes.c_double, _D, _D]
                    self.c_fns[f.name] = cf

    def accumulators(self) -> tuple[list, LinkAccumulator]:
        """Fresh accumulators: one per phase for the flow points, one for the states at jumps."""
        flows = [LinkAccumulator(fl.specs, self.pairs) for fl, _ in self.fns]
        return flows, LinkAccumulator(self.fns[0][1].specs, self.pairs)

    def evaluate(self, phase: int, which: int, t, X, j, br, p, constants, tol: Tolerance,
                 acc: LinkAccumulator) -> dict:
        """Fold the links of ``phase``'s flow (``which = 0``) or jump (1) Function at the points into ``acc``.

        ``p`` is the closed loop's ``p_value``, ``constants`` the phase's ComponentConstants (thetas,
        eps_bar, mu_bar1); returns the exported per-point values by name (arrays N x size).
        """
        f = self.fns[phase][which]
        t = np.ascontiguousarray(t, dtype=float).reshape(-1)
        n = t.size
        X = np.ascontiguousarray(X, dtype=float).reshape(n, self.nx)
        jj = np.ascontiguousarray(j, dtype=float).reshape(n)
        br = np.ascontiguousarray(np.broadcast_to(br, (n,)), dtype=float)
        pv = np.ascontiguousarray(np.append(np.asarray(p, dtype=float).reshape(self.np), 0.0))  # never NULL
        th1 = np.array([c.theta1 for c in constants], dtype=float)
        th2 = np.array([c.theta2 for c in constants], dtype=float)
        kc = np.array([c.eps_bar for c in constants] + [c.mu_bar1 for c in constants], dtype=float)
        exports = np.empty((n, max(f.n_exp, 1)))
        acc.points += n
        if n and self.lib is not None:
            self._compiled(f, n, t, X, jj, br, pv, th1, th2, kc, tol, exports, acc.rows)
        elif n:
            exports = self._vm(f, t, X, jj, br, pv[:self.np], th1, th2, kc, tol, acc)
        return {name: exports[:, off:off + size] for name, off, size in f.exports}

    def _compiled(self, f: KernelFunction, n: int, t, X, jj, br, pv, th1, th2, kc, tol, exports, rows) -> None:
        """The generated C over the points; above :data:`SPLIT_POINTS` on a machine with two cores or more, the
        second half in a thread of its own (ctypes calls run without the interpreter lock) into fresh rows,
        merged after the first half's (:func:`~.links.merge_rows`: the same rows as one pass, bit for bit)."""
        cf, a = self.c_fns[f.name], (lambda v, k=0: ctypes.cast(v.ctypes.data + k * v.strides[0], _D))
        m = n // 2 if n >= SPLIT_POINTS and _CORES > 1 else n
        status = [0, 0]

        def part(slot: int, lo: int, hi: int, out) -> None:
            status[slot] = cf(hi - lo, a(t, lo), a(X, lo), a(jj, lo), a(br, lo), a(pv), a(th1), a(th2), a(kc),
                              tol.rtol, tol.atol, a(exports, lo), a(out))
        second = None
        if m < n:
            later = empty_rows(rows.shape[0])
            second = threading.Thread(target=part, args=(1, m, n, later), name="etdac-kernel")
            second.start()
        part(0, 0, m, rows)
        if second is not None:
            second.join()
            merge_rows(rows, later)
        if status != [0, 0]:
            raise RuntimeError("the generated verification kernel failed")

    @staticmethod
    def _vm(f: KernelFunction, t, X, jj, br, p, th1, th2, kc, tol, acc) -> np.ndarray:
        """CasADi's virtual machine, mapped over the points; links reduced by :func:`summarise`."""
        from .samples import CHUNK
        rows = []
        for a in range(0, t.size, CHUNK):
            b = min(a + CHUNK, t.size)
            res = f.fn.map(b - a)(t[None, a:b], X[a:b].T, p, th1, th2, kc)   # one column each: broadcast
            rows.append(np.asarray(res).T)
        R = np.concatenate(rows)
        E, L = f.n_exp, f.n_links
        for k, (_, s) in enumerate(f.specs):
            # one column as a 2-D link (N x 1): its agent/edge index is the column's
            extra = R[:, E + 2 * L + k:E + 2 * L + k + 1] * br[:, None] if s.extra is not None else None
            lk = Link(s.label, R[:, E + k:E + k + 1], R[:, E + L + k:E + L + k + 1], t, jj.astype(np.int64), s.component, s.phase,
                      None if s.agent is None else np.array([s.agent]), None if s.edge is None else np.array([s.edge]),
                      acc.pairs, tol, s.kind, extra)
            summ = summarise(lk)
            if summ is not None:
                acc.add_vm(k, summ)
        return R[:, :max(E, 1)]


def check_kernel(cl) -> CheckKernel:
    """The kernel of ``cl``'s structure (built once per structure and kept with it).

    For a mechanism other than the paper's law, the kernel of :mod:`.mechanism_checks` (no V, no proof
    steps: they do not apply to it, and are not compiled)."""
    from ..integrators.native import compiler
    compiled = os.environ.get("ETDAC_VERIFY_KERNEL", "c") != "casadi" and compiler() is not None
    if cl.scenario.mechanism.is_paper:
        return cl.derived(("check_kernel", compiled), lambda: CheckKernel(cl, compiled))
    from .mechanism_checks import phase_functions as mechanism_functions
    return cl.derived(("mechanism_kernel", compiled), lambda: CheckKernel(cl, compiled, mechanism_functions))
