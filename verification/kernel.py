"""The closed loop's outputs and V-derivatives at many points, as generated C.

Verification evaluates ``ClosedLoop.outputs`` and the derivatives of V
(:func:`.derivatives.derivatives_function`) at every Gauss-Lobatto node of every
step: tens of millions of points on a long run.  Through CasADi's virtual
machine that costs ~15 us per point plus the conversion of the results; here
the same CasADi expressions are generated as C (``casadi.CodeGenerator``),
driven by a loop over the points that writes into a NumPy buffer, compiled
once per model with :func:`etdac.integrators.native.build_library` and
cached.  The parameters ``p`` are an argument of the generated code, so the
kernel is built once per structure, whatever the values.  Without a C compiler
the CasADi path is used; both evaluate the same expressions (a test compares them).
"""

from __future__ import annotations

import ctypes
import os
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

_D = ctypes.POINTER(ctypes.c_double)


class PointKernel:
    """``(t, X, p, theta1, theta2) ->`` (outputs, derivatives) of every phase, in C."""

    def __init__(self, cl) -> None:
        from ..integrators.native import _cflags, build_library
        from ..model.closed_loop import OUTPUT_NAMES
        from .derivatives import DER_NAMES, derivatives_function
        self.layout = []          # per phase: [(name, kind, offset, size)]
        fns, drivers = [], []
        for k in range(len(cl.components)):
            ncomp = len(cl.components[k])
            th1, th2 = ca.SX.sym("theta1", ncomp), ca.SX.sym("theta2", ncomp)
            outs = cl.outputs[k](cl.t, cl.xs, cl.p)
            ders = derivatives_function(cl, k)(cl.t, cl.xs, cl.p, th1, th2)
            parts, lay, off = [], [], 0
            for name, e in list(zip(OUTPUT_NAMES, outs)) + list(zip(DER_NAMES, ders)):
                kind = "out" if len(lay) < len(OUTPUT_NAMES) else "der"
                e = ca.densify(ca.vec(e))
                lay.append((name, kind, off, int(e.numel())))
                off += int(e.numel())
                parts.append(e)
            f = ca.Function(f"vk_{k}", [cl.t, cl.xs, cl.p, th1, th2], [ca.vertcat(*parts)])
            fns.append(f)
            self.layout.append((lay, off))
            drivers.append(_driver(k, f, cl.layout.size, off))
        with tempfile.TemporaryDirectory() as tmp:
            cg = ca.CodeGenerator("vk.c", {"with_header": False, "casadi_real": "double", "casadi_int": "long long"})
            for f in fns:
                cg.add(f)
            cg.generate(tmp + os.sep)
            source = Path(tmp, "vk.c").read_text() + "\n".join(drivers)
        self.lib = ctypes.CDLL(str(build_library(source, "etdac_verify", _cflags(len(source)))))
        self.nx, self.np = cl.layout.size, cl.p_layout.size
        self.fn = []
        for k in range(len(fns)):
            f = getattr(self.lib, f"etdac_vk_{k}")
            f.restype = ctypes.c_int
            f.argtypes = [ctypes.c_longlong, _D, _D, _D, _D, _D, _D]
            self.fn.append(f)

    def __call__(self, phase: int, t, X, p, theta1, theta2) -> tuple[dict, dict]:
        lay, nrow = self.layout[phase]
        t = np.ascontiguousarray(t, dtype=float)
        X = np.ascontiguousarray(X, dtype=float).reshape(t.size, self.nx)
        pv = np.ascontiguousarray(np.append(np.asarray(p, dtype=float).reshape(self.np), 0.0))  # never NULL
        th1, th2 = np.ascontiguousarray(theta1, dtype=float), np.ascontiguousarray(theta2, dtype=float)
        out = np.empty((t.size, nrow))
        if t.size:
            p = lambda a: a.ctypes.data_as(_D)  # noqa: E731
            if self.fn[phase](t.size, p(t), p(X), p(pv), p(th1), p(th2), p(out)) != 0:
                raise RuntimeError("the generated verification kernel failed")
        res = {"out": {}, "der": {}}
        for name, kind, off, size in lay:
            res[kind][name] = out[:, off:off + size]
        return res["out"], res["der"]


def _driver(k: int, f: ca.Function, nx: int, nrow: int) -> str:
    return f"""
int etdac_vk_{k}(long long n, const double *t, const double *X, const double *p, const double *th1,
                 const double *th2, double *out) {{
  const double *arg[{max(f.sz_arg(), 5)}];
  double *res[{max(f.sz_res(), 1)}];
  long long iw[{max(f.sz_iw(), 1)}];
  double w[{max(f.sz_w(), 1)}];
  long long i;
  for (i = 0; i < n; i++) {{
    arg[0] = t + i; arg[1] = X + i * {nx}; arg[2] = p; arg[3] = th1; arg[4] = th2;
    res[0] = out + i * {nrow};
    if (vk_{k}(arg, res, iw, w, 0)) return 1;
  }}
  return 0;
}}
"""


def point_kernel(cl) -> PointKernel | None:
    """The compiled kernel of ``cl``'s structure (built once per structure and kept), or None without a C compiler."""
    from ..integrators.native import compiler
    if os.environ.get("ETDAC_VERIFY_KERNEL", "c") == "casadi" or compiler() is None:
        return None
    return cl.derived("point_kernel", lambda: PointKernel(cl))
