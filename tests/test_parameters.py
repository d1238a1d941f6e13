"""Parameters as the input p: the expressions (and the generated C) depend on the structure only.

The closed loop's Functions take ``p`` (gains and the references' literals) as
an input, so two scenarios that differ only in values share one symbolic
closed loop and one compiled library.  Checked here: the values really flow
through ``p`` (against the independent NumPy closed loop at random
parameters, per-edge and per-agent values all distinct), the structure key
ignores exactly the values, and a second process with other values does not
call the C compiler.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap
import tomllib
from importlib import resources

import casadi as ca
import numpy as np
import pytest

from etdac.integrators import native
from etdac.integrators.baselines import NumpyClosedLoop
from etdac.model import toml_write
from etdac.model.closed_loop import build_closed_loop
from etdac.model.expressions import parse_expression
from etdac.model.pvector import structure_key
from etdac.model.scenario import scenario_from_dict

EPS = np.finfo(float).eps


def paper_dict() -> dict:
    return tomllib.loads(resources.files("etdac").joinpath("data", "paper.toml").read_text(encoding="utf-8"))


def other_values(seed: int = 7) -> dict:
    """The paper's structure with different fbar, delta, alpha, beta, sigma, nu, gamma, mu, seed and references' literals."""
    d = paper_dict()
    rng = np.random.default_rng(seed)
    par = d["parameters"]
    n = d["agents"]
    par["fbar"] = [float(v) for v in rng.uniform(5, 15, n)]
    par["delta"] = [float(v) for v in rng.uniform(0.5, 2, n)]
    par["alpha"] = [float(v) for v in rng.uniform(0.005, 0.02, n)]
    par["beta"] = [float(v) for v in rng.uniform(50, 150, n)]
    edges = sorted({(min(a, b), max(a, b)) for ph in d["topology"] for a, b in ph["edges"]})
    par["sigma"] = {f"{a}-{b}": float(rng.uniform(1, 10)) for a, b in edges}
    par["nu"] = {f"{a}-{b}": float(rng.uniform(1, 10)) for a, b in edges}
    par["gamma"], par["mu1"], par["mu2"] = 1.3, 0.7, 0.02
    d["seed"] = seed
    # same shapes A*sin(B*t) / A*cos(B*t), other literals
    d.pop("bounds", None)  # the new amplitudes exceed the paper's eps1
    d["references"]["r"] = [f"{1.5 * i}*{'sin' if i % 2 else 'cos'}({0.07 * i}*t)" for i in range(1, n + 1)]
    return d


def test_expression_constants_stand_in_for_the_literals():
    e = parse_expression("2*sin(0.5*t + 1) - where(t < 3, 4, 0.25)**2")
    assert e.constants == (2.0, 0.5, 1.0, 3.0, 4.0, 0.25)
    assert e.shape == parse_expression("7*sin(1.5*t + 9) - where(t < 1, 2, 8)**2").shape
    assert e.shape != parse_expression("2*sin(0.5*t + 1) - where(t < 3, 4, 0.25)**3").shape
    t, c = ca.SX.sym("t"), ca.SX.sym("c", len(e.constants))
    f = ca.Function("f", [t, c], [e.to_casadi(t, [c[k] for k in range(c.numel())])])
    for tt in (0.0, 1.7, 3.0, 5.2):
        assert float(f(tt, e.constants)) == pytest.approx(float(e(tt)), rel=4 * EPS, abs=4 * EPS)
    # other values, same Function: 1*sin(1*t + 0) - where(t < 1, 0, 0)**2 at t = 2
    assert float(f(2.0, (1, 1, 0, 1, 0, 0))) == pytest.approx(math.sin(2.0), abs=1e-15)


def test_scenarios_that_differ_in_values_share_the_expressions():
    a = scenario_from_dict(paper_dict()).with_t_final(1.0)
    b = scenario_from_dict(other_values()).with_t_final(1.0)
    assert structure_key(a) == structure_key(b)
    ca_, cb = build_closed_loop(a), build_closed_loop(b)
    assert ca_.system.phases[0].rhs is cb.system.phases[0].rhs  # one symbolic closed loop per structure
    assert not np.array_equal(ca_.system.p_value, cb.system.p_value)
    assert ca_.system.structure == cb.system.structure
    # a different topology or reference shape is a different structure
    d = other_values()
    d["references"]["r"][0] = "1*sin(0.1*t)**2"
    assert structure_key(scenario_from_dict(d)) != structure_key(b)
    d = other_values()
    d["topology"][1]["edges"] = d["topology"][1]["edges"][:-1]
    assert structure_key(scenario_from_dict(d)) != structure_key(b)


def test_values_reach_every_term_through_p():
    """The shared expressions at scenario b's p equal the independent NumPy closed loop of b."""
    sc = scenario_from_dict(other_values())
    cl = build_closed_loop(paper_like := sc)
    sysm = cl.system
    np_loop = NumpyClosedLoop(paper_like)
    rhs = [ca.Function("r", [sysm.t, sysm.x, sysm.m, sysm.p], [ph.rhs]) for ph in sysm.phases]
    jumps = ca.Function("J", [sysm.t, sysm.x, sysm.p], [ca.horzcat(*sysm.jumps)])
    lay, n = sc.layout, sc.n_agents
    rng = np.random.default_rng(3)
    for _ in range(30):
        t = float(rng.uniform(0, 20))
        y = np.concatenate([rng.uniform(-5, 5, n), rng.uniform(1, 100, 4 * len(sc.edges)),
                            rng.uniform(0, 10, n), rng.uniform(-10, 10, n)])
        for k in range(len(sc.phases)):
            want = np_loop.rhs(t, y, k)
            out = cl.evaluate_outputs(k, [t], y[None, :])
            e, eta = out["e"][0], out["eta"][0]
            m = np.concatenate([np.sign(e) + (e == 0), np.sign(eta) + (eta == 0)])
            got = np.asarray(rhs[k](t, y, m, sysm.p_value)).reshape(-1)
            scale = np.abs(want) + np.abs(y).max() * 1e3
            assert np.all(np.abs(got - want) <= 64 * EPS * scale), k
            true = np.asarray(cl.flows[k](t, y, sysm.p_value)).reshape(-1)
            assert np.all(np.abs(true - want) <= 64 * EPS * scale), k
        J = np.asarray(jumps(t, y, sysm.p_value))
        r = np_loop.r(t)
        for i in range(n):
            assert J[lay.f.start + i, i] == sc.parameters.fbar[i]
            assert J[lay.x_hat.start + i, i] == pytest.approx(y[i] + r[i], rel=4 * EPS, abs=4 * EPS)


@pytest.mark.skipif(native.compiler() is None, reason="needs a C compiler")
def test_other_values_and_seed_do_not_call_the_compiler(tmp_path):
    """Empty cache: the paper scenario builds C once (the event loop and the verification kernel); other
    f, delta, beta, sigma, ... and seed reuse both (the analysis Functions take p like the system's)."""
    log = tmp_path / "cc.log"
    cc = tmp_path / "cc"
    real = native.compiler()
    cc.write_text(f"#!/bin/sh\necho \"$@\" >> '{log}'\nexec '{real}' \"$@\"\n")
    cc.chmod(0o755)
    other = tmp_path / "other.toml"
    other.write_text(toml_write.dumps(other_values(seed=11)))
    env = dict(os.environ, CC=str(cc), ETDAC_CACHE=str(tmp_path / "cache"), ETDAC_CFLAGS="-O0")
    script = textwrap.dedent("""
        import sys
        from etdac.integrators.hybrid import Backend, SolverSettings, simulate
        from etdac.model.closed_loop import build_closed_loop
        from etdac.model.scenario import load_scenario, paper_scenario
        from etdac.verification import verify
        from etdac.verification.kernel import check_kernel
        sc = (paper_scenario() if sys.argv[1] == "paper" else load_scenario(sys.argv[1])).with_t_final(0.02)
        cl = build_closed_loop(sc)
        sol = simulate(cl.system, SolverSettings(backend=Backend.NATIVE))
        assert sol.termination.success and len(sol.jumps) > 8, sol.termination
        assert check_kernel(cl).lib is not None
        print(len(sol.jumps), verify(sol, cl).get("thm1.invariants").status)
    """)
    counts = []
    for target in ("paper", str(other), "paper"):
        proc = subprocess.run([sys.executable, "-c", script, target], env=env, capture_output=True, text=True,
                              timeout=600)
        assert proc.returncode == 0, proc.stderr[-2000:]
        counts.append(log.read_text().count("\n") if log.exists() else 0)
    assert counts == [2, 2, 2], counts  # two compiler invocations in all, both the first run's
    libraries = sorted(p.name for p in (tmp_path / "cache").iterdir() if p.suffix == ".so")
    assert len(libraries) == 2, libraries


@pytest.mark.skipif(native.compiler() is None, reason="needs a C compiler")
def test_two_processes_build_a_missing_model_once(tmp_path):
    """Two processes that need the same uncached model at the same moment (two sweep workers on their first
    run): the build lock lets one call the compiler and the other load its library, so the cache holds one
    authentic library and the compiler ran once.  Both processes wait at a barrier (files) before asking for
    the model, and the compiler wrapper sleeps, so without the lock both would compile."""
    log, cc = tmp_path / "cc.log", tmp_path / "cc"
    real = native.compiler()
    cc.write_text(f"#!/bin/sh\necho \"$@\" >> '{log}'\nsleep 2\nexec '{real}' \"$@\"\n")
    cc.chmod(0o755)
    env = dict(os.environ, CC=str(cc), ETDAC_CACHE=str(tmp_path / "cache"), ETDAC_CFLAGS="-O0")
    script = textwrap.dedent("""
        import pathlib, sys, time
        from etdac.integrators.compiled import compile_system
        from etdac.integrators.native import NativeModel
        from etdac.integrators.tableau import DP5
        from etdac.model.closed_loop import build_closed_loop
        from etdac.model.scenario import paper_scenario
        cs = compile_system(build_closed_loop(paper_scenario().with_t_final(0.02)).system, DP5)
        barrier = pathlib.Path(sys.argv[1])
        (barrier / sys.argv[2]).touch()
        deadline = time.monotonic() + 300
        while len(list(barrier.iterdir())) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        print(NativeModel(cs).so_path)
    """)
    barrier = tmp_path / "barrier"
    barrier.mkdir()
    procs = [subprocess.Popen([sys.executable, "-c", script, str(barrier), name], env=env, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE) for name in ("a", "b")]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0, err[-2000:]
    assert outs[0][0] == outs[1][0]  # the same library
    assert log.read_text().count("\n") == 1  # one compiler invocation in all
    libraries = [p for p in (tmp_path / "cache").iterdir() if p.suffix == ".so"]
    assert len(libraries) == 1 and native._authentic(libraries[0]), libraries
