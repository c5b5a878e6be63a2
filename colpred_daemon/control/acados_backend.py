"""acados backend: SQP-RTI, Gauss-Newton, HPIPM (partial condensing), generated C, cached.

The OCP of ``ocp.py`` becomes an ``AcadosOcp`` with a NONLINEAR_LS cost (the collision score is
the residual ``avoid * exp(logit/2)``, see ocp.py) and a (soft) nonlinear constraint ``h``.

Code cache: ``<cache>/<hash>/`` with ``hash`` = sha256 of (head fingerprint = weights or analytic
head constants, camera mount, every config field that reaches the generated code, acados and
casadi versions, CODE_VERSION). A second start with the same hash loads the compiled library
without regenerating or compiling. ``<cache>`` is ``cfg.cache_dir`` or
``${XDG_CACHE_HOME:-~/.cache}/colpred-daemon/acados``; never the repository. A file lock
serialises concurrent builds of the same hash.

The per-step calls (parameters, x0, solve, read the horizon) go straight to the generated
library through ctypes with argtypes prepared once: the template's convenience ``set``/``get``
re-declare argtypes and allocate on every call, which costs more than the RTI step itself.
"""
from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import fcntl
import functools
import hashlib
import inspect
import io
import json
import math
import os
import platform
import subprocess
import time
from importlib import metadata
from pathlib import Path

import numpy as np

from . import c_stdout
from .acados_env import setup_acados
from .backend import SolveResult
from .config import NMPCConfig
from .dynamics import NU, NX, V
from .ocp import H_LOWER, OcpDescription, initial_guess

CODE_VERSION = "colpred-acados-1"
# Config fields that do not reach the generated code (changing them must not rebuild).
_RUNTIME_FIELDS = {"rate_hz", "speed", "arrival_radius", "altitude_reference", "avoidance",
                   "setpoint_lookahead_s", "setpoint_lateral_lead", "cache_dir", "backend", "casadi_solver",
                   "casadi_max_iter", "casadi_hessian", "rti_iterations", "drone_radius",
                   "stopping_tail_weight", "stopping_margin_m"}

_c_void_p, _c_int, _c_char_p = ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p
_dbl_p = ctypes.POINTER(ctypes.c_double)


def default_cache_root() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "colpred-daemon" / "acados"


def _version(pkg: str) -> str:
    try:
        return metadata.version(pkg)
    except metadata.PackageNotFoundError:
        return "?"


def _source_digest() -> str:
    """Digest of the code that shapes the generated C (edits invalidate the cache): the model,
    head and OCP modules and the two functions here that write the acados problem."""
    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for mod in ("ocp.py", "dynamics.py", "heads.py"):
        h.update((here / mod).read_bytes())
    for fn in (_make_acados_ocp, _gn_nls_cost_codegen):
        h.update(inspect.getsource(fn).encode())
    return h.hexdigest()


def solver_hash(ocp: OcpDescription) -> str:
    cfg_code = {k: v for k, v in dataclasses.asdict(ocp.cfg).items() if k not in _RUNTIME_FIELDS}
    key = {
        "code": CODE_VERSION,
        "source": _source_digest(),
        "head": ocp.head.fingerprint(),
        "mount": [float(v) for v in ocp.mount.position],
        "cfg": cfg_code,
        "acados": _version("comma-deps-acados"),
        "casadi": _version("casadi"),
        "machine": platform.machine(),
    }
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:20]


def _make_acados_ocp(ocp: OcpDescription, name: str, export_dir: Path):
    from acados.acados_template import AcadosModel, AcadosOcp

    cfg: NMPCConfig = ocp.cfg
    model = AcadosModel()
    model.name = name
    model.x, model.u, model.p = ocp.x, ocp.u, ocp.p
    import casadi as ca

    model.xdot = type(ocp.x).sym("xdot", NX)
    model.f_expl_expr = ocp.f_expl
    model.f_impl_expr = model.xdot - ocp.f_expl
    model.cost_y_expr = ocp.y
    model.cost_y_expr_e = ocp.y_e
    model.con_h_expr = ocp.h
    model.con_h_expr_e = ocp.h

    aocp = AcadosOcp()
    aocp.model = model
    aocp.dims.N = cfg.nodes
    # Stage 0: x_0 is fixed, so only the input effort can change (the tracking residuals and
    # the score at node 0 are constants): a linear LS on u, no network code for that stage.
    aocp.cost.cost_type_0 = "LINEAR_LS"
    aocp.cost.Vx_0 = np.zeros((NU, NX))
    aocp.cost.Vu_0 = np.eye(NU)
    aocp.cost.W_0 = np.diag(ocp.w_diag[ocp.u_slice])
    aocp.cost.yref_0 = np.zeros(NU)
    aocp.cost.cost_type = "NONLINEAR_LS"
    aocp.cost.cost_type_e = "NONLINEAR_LS"
    aocp.cost.W = np.diag(ocp.w_diag)
    aocp.cost.W_e = np.diag(ocp.w_e_diag)
    aocp.cost.yref = np.zeros(ocp.w_diag.size)
    aocp.cost.yref_e = np.zeros(ocp.w_e_diag.size)

    c = aocp.constraints
    c.x0 = np.zeros(NX)
    c.idxbu = np.arange(NU)
    c.lbu, c.ubu = ocp.u_min.copy(), ocp.u_max.copy()
    c.idxbx = np.array([V])
    c.lbx, c.ubx = np.array([0.0]), np.array([cfg.v_max])
    c.idxbx_e = np.array([V])
    v_end = cfg.terminal_speed_max if cfg.terminal_braking else cfg.v_max
    c.lbx_e, c.ubx_e = np.array([0.0]), np.array([v_end])
    c.lh, c.uh = np.array([H_LOWER]), np.array([cfg.collision_bound])
    c.lh_e, c.uh_e = np.array([H_LOWER]), np.array([cfg.collision_bound])
    if cfg.slack_l1 > 0 or cfg.slack_l2 > 0:
        c.idxsh = np.array([0])
        c.idxsh_e = np.array([0])
        for suffix in ("", "_e"):
            # The lower side (h >= -1) is never active, but a zero-cost lower slack makes the
            # QP's slack block singular (HPIPM then stalls at max iterations): penalise it too.
            setattr(aocp.cost, "zl" + suffix, np.array([cfg.slack_l1]))
            setattr(aocp.cost, "Zl" + suffix, np.array([cfg.slack_l2]))
            setattr(aocp.cost, "zu" + suffix, np.array([cfg.slack_l1]))
            setattr(aocp.cost, "Zu" + suffix, np.array([cfg.slack_l2]))
    aocp.parameter_values = np.zeros(ocp.layout.n)

    o = aocp.solver_options
    o.tf = cfg.horizon_s
    o.qp_solver = cfg.qp_solver
    o.hessian_approx = "GAUSS_NEWTON"
    o.integrator_type = "ERK"
    o.sim_method_num_stages = 4  # classic RK4, identical to dynamics.ca_rk4
    o.sim_method_num_steps = cfg.integrator_steps
    o.nlp_solver_type = "SQP_RTI"
    o.qp_solver_iter_max = cfg.qp_max_iter
    o.qp_solver_warm_start = 0  # cold IPM start: robust when the active set jumps (new image)
    o.qp_solver_cond_N = cfg.qp_cond_nodes
    o.hpipm_mode = cfg.qp_hpipm_mode
    o.print_level = 0
    # Plain -O2: in an interleaved A/B of the whole RTI step, -march=native was 15% slower
    # (time_lin 0.81 vs 0.69 ms); -O1 was slower in a per-function test, -O3 no better.
    o.ext_fun_compile_flags = "-O2"
    aocp.code_export_directory = str(export_dir)
    return aocp


def _gn_nls_cost_codegen(model, cost_name: str, stage_type: str, opts: dict, *,
                         ocp: OcpDescription) -> None:
    """Drop-in for the template's ``generate_c_code_nls_cost`` for Gauss-Newton solvers.

    * The template always also generates the exact Hessian of the residuals (``*_hess.c``); for
      the network head that is the second derivative of a 3-layer tanh network, a C file gcc
      needs minutes and ~5 GB of memory for, and Gauss-Newton never calls it. We emit the same
      function (name and inputs) returning a zero matrix instead.
    * The Jacobian is assembled by the chain rule through the scalar logit,
      J = dy/dux|_logit + dy/dlogit * dlogit/dux, so the network is differentiated in reverse
      mode once (one adjoint sweep) instead of once per residual row or per (u, x) direction.
    """
    import casadi as ca

    x, z, p, u = model.x, model.z, model.p, model.u
    sym = type(x)  # ca.SX or ca.MX, as built by ocp.py
    if stage_type == "terminal":
        middle, u, y_l = "_cost_y_e", sym.sym("u", 0, 0), ocp.y_e_l
    elif stage_type == "path":
        middle, y_l = "_cost_y", ocp.y_l
    else:
        raise ValueError(f"unexpected NLS cost stage {stage_type!r} (stage 0 is LINEAR_LS)")
    cost_dir = Path(opts["code_export_directory"]) / f"{model.name}_cost"
    cost_dir.mkdir(parents=True, exist_ok=True)
    cg = dict(mex=False, casadi_int="int", casadi_real="double")
    ux = ca.vertcat(u, x)
    lsym, logit = ocp.logit_sym, ocp.logit
    jac_l = ca.jacobian(y_l, ux) + ca.mtimes(ca.jacobian(y_l, lsym), ca.jacobian(logit, ux))
    y_expr = ca.substitute(y_l, lsym, logit)
    jac = ca.substitute(jac_l, lsym, logit)
    y = sym.sym("y", y_expr.numel(), 1)
    funs = [
        ca.Function(cost_name + middle + "_fun", [x, u, z, p], [y_expr]),
        ca.Function(cost_name + middle + "_fun_jac_ut_xt", [x, u, z, p],
                    [y_expr, jac.T, ca.jacobian(y_expr, z)]),
        ca.Function(cost_name + middle + "_hess", [x, u, z, y, p],
                    [sym(ux.numel(), ux.numel())]),  # structurally zero
    ]
    cwd = os.getcwd()
    try:
        os.chdir(cost_dir)  # CasADi's generate() writes into the working directory
        for f in funs:
            f.generate(f.name(), cg)
    finally:
        os.chdir(cwd)


def _build(ocp: OcpDescription, name: str, json_file: Path, export_dir: Path) -> None:
    from acados.acados_template import AcadosOcpSolver
    from acados.acados_template import acados_ocp_solver as aos

    aocp = _make_acados_ocp(ocp, name, export_dir)
    original = aos.generate_c_code_nls_cost
    aos.generate_c_code_nls_cost = functools.partial(_gn_nls_cost_codegen, ocp=ocp)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            AcadosOcpSolver.generate(aocp, json_file=str(json_file))
    finally:
        aos.generate_c_code_nls_cost = original
    jobs = str(max(1, min(4, os.cpu_count() or 1)))  # the network files compile independently
    for target in ("clean_ocp_shared_lib", "ocp_shared_lib"):
        r = subprocess.run(["make", "-j", jobs, target], cwd=export_dir, capture_output=True, text=True)
        if r.returncode != 0:
            tail = (r.stderr or r.stdout).strip().splitlines()[-5:]
            raise RuntimeError(f"acados solver compilation failed in {export_dir}: " + " | ".join(tail))


class AcadosBackend:
    name = "acados"

    def __init__(self, ocp: OcpDescription, cache_root: Path | None = None) -> None:
        t0 = time.perf_counter()
        setup_acados()
        from acados.acados_template import AcadosOcpSolver

        # acados printf()s failed QPs on fd 1: into the structured log instead (c_stdout.py)
        self._c_out = c_stdout.install()

        self.ocp = ocp
        cfg = ocp.cfg
        self.n_nodes = cfg.nodes
        self.n_p = ocp.layout.n
        self.hash = solver_hash(ocp)
        root = Path(cache_root) if cache_root else (Path(cfg.cache_dir) if cfg.cache_dir else default_cache_root())
        self.cache_dir = root / self.hash
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        name = f"colpred_{self.hash[:10]}"
        export_dir = self.cache_dir / "c_generated_code"
        json_file = self.cache_dir / "acados_ocp.json"
        lib = export_dir / f"libacados_ocp_solver_{name}.so"
        with open(self.cache_dir / ".lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            self.cached = lib.exists() and json_file.exists()
            if not self.cached:
                _build(ocp, name, json_file, export_dir)
        t1 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):
            self._solver = AcadosOcpSolver(None, json_file=str(json_file), build=False,
                                           generate=False, verbose=False)
        self.compile_s = 0.0 if self.cached else t1 - t0
        self.load_s = time.perf_counter() - t1
        self._bind(name)
        self._has_guess = False

    # -- fast ctypes path -------------------------------------------------------------------
    def _bind(self, name: str) -> None:
        s = self._solver
        lib = s.shared_lib
        self._cfg_p, self._dims_p = s.nlp_config, s.nlp_dims
        self._in_p, self._out_p, self._solver_p = s.nlp_in, s.nlp_out, s.nlp_solver
        self._capsule = s.capsule
        self._update_params = getattr(lib, f"{name}_acados_update_params")
        self._update_params.argtypes = [_c_void_p, _c_int, _dbl_p, _c_int]
        self._update_params.restype = _c_int
        self._solve = getattr(lib, f"{name}_acados_solve")
        self._solve.argtypes = [_c_void_p]
        self._solve.restype = _c_int
        self._reset = getattr(lib, f"{name}_acados_reset")
        self._reset.argtypes = [_c_void_p, _c_int]
        self._reset.restype = _c_int
        self._cons_set = lib.ocp_nlp_constraints_model_set
        self._cons_set.argtypes = [_c_void_p] * 3 + [_c_int, _c_char_p, _c_void_p]
        self._out_set = lib.ocp_nlp_out_set
        self._out_set.argtypes = [_c_void_p] * 3 + [_c_int, _c_char_p, _c_void_p]
        self._out_get = lib.ocp_nlp_out_get
        self._out_get.argtypes = [_c_void_p] * 3 + [_c_int, _c_char_p, _c_void_p]
        self._nlp_get = lib.ocp_nlp_get
        self._nlp_get.argtypes = [_c_void_p, _c_void_p, _c_char_p, _c_void_p]
        self._opts_set = lib.ocp_nlp_solver_opts_set
        self._opts_set.argtypes = [_c_void_p, _c_void_p, _c_char_p, _c_void_p]
        self._opts_p = s.nlp_opts
        self._phase = ctypes.c_int(0)
        self._prepared = False
        # Preallocated buffers; their pointers are taken once.
        n = self.n_nodes
        self._x0 = np.zeros(NX)
        self._xs = np.zeros((n + 1, NX))
        self._us = np.zeros((n, NU))
        self._pbuf = np.zeros((n + 1, self.n_p))
        self._iter = np.zeros(1, dtype=np.int64)
        self._x0_p = self._x0.ctypes.data_as(_c_void_p)
        self._x_ptrs = [self._xs[k].ctypes.data_as(_c_void_p) for k in range(n + 1)]
        self._u_ptrs = [self._us[k].ctypes.data_as(_c_void_p) for k in range(n)]
        self._p_ptrs = [self._pbuf[k].ctypes.data_as(_dbl_p) for k in range(n + 1)]
        self._iter_p = self._iter.ctypes.data_as(_c_void_p)
        # ctypes argument objects built once (converting ints/bytes on every call adds up)
        self._capsule = _c_void_p(self._capsule)
        self._cfg_p, self._dims_p = _c_void_p(self._cfg_p), _c_void_p(self._dims_p)
        self._in_p, self._out_p = _c_void_p(self._in_p), _c_void_p(self._out_p)
        self._opts_p = _c_void_p(self._opts_p)
        self._stage = [_c_int(k) for k in range(n + 1)]
        self._n_p_c = _c_int(self.n_p)
        self._f_x, self._f_u = _c_char_p(b"x"), _c_char_p(b"u")
        self._f_lbx, self._f_ubx = _c_char_p(b"lbx"), _c_char_p(b"ubx")

    def _set_traj(self, xs: np.ndarray, us: np.ndarray) -> None:
        self._xs[:] = xs
        self._us[:] = us
        for k in range(self.n_nodes + 1):
            self._out_set(self._cfg_p, self._dims_p, self._out_p, self._stage[k], self._f_x, self._x_ptrs[k])
        for k in range(self.n_nodes):
            self._out_set(self._cfg_p, self._dims_p, self._out_p, self._stage[k], self._f_u, self._u_ptrs[k])

    def set_guess(self, xs: np.ndarray, us: np.ndarray) -> None:
        self._set_traj(xs, us)
        self._has_guess = True
        self._prepared = False

    def reset(self) -> None:
        self._reset(self._capsule, 1)
        self._has_guess = False
        self._prepared = False

    def _set_phase(self, phase: int) -> None:
        if self._phase.value != phase:
            self._phase.value = phase
            self._opts_set(self._cfg_p, self._opts_p, b"rti_phase", ctypes.byref(self._phase))

    def _set_params(self, params: np.ndarray) -> None:
        np.copyto(self._pbuf, params)
        for k in range(self.n_nodes + 1):
            self._update_params(self._capsule, self._stage[k], self._p_ptrs[k], self._n_p_c)

    def prepare(self, x_guess0: np.ndarray, params: np.ndarray) -> int:
        """RTI preparation phase (linearise at the current iterate with ``params``) ahead of the
        next :meth:`solve`, which then only runs the feedback phase (QP with the new x0)."""
        if not self._has_guess:
            self.set_guess(*initial_guess(x_guess0, self.n_nodes))
        self._set_params(params)
        self._set_phase(1)
        status = self._solve(self._capsule)
        self._prepared = status in (0, 2)
        if not self._prepared and self._c_out is not None:
            self._c_out.flush()  # its line reaches the log now, not at some later printf
        return int(status)

    def discard_preparation(self) -> None:
        """The next :meth:`solve` runs a full iteration (its parameters changed meanwhile)."""
        self._prepared = False

    @property
    def prepared(self) -> bool:
        return self._prepared

    def solve(self, x0: np.ndarray, params: np.ndarray, iterations: int = 1) -> SolveResult:
        t0 = time.perf_counter()
        if not self._has_guess:
            self.set_guess(*initial_guess(x0, self.n_nodes))
        self._x0[:] = x0
        self._cons_set(self._cfg_p, self._dims_p, self._in_p, self._stage[0], self._f_lbx, self._x0_p)
        self._cons_set(self._cfg_p, self._dims_p, self._in_p, self._stage[0], self._f_ubx, self._x0_p)
        status = 0
        if self._prepared and iterations == 1:
            # Split RTI: the QP was built by prepare(); only the feedback phase is left.
            self._set_phase(2)
            status = self._solve(self._capsule)
        else:
            self._set_params(params)
            self._set_phase(0)
            for _ in range(iterations):
                status = self._solve(self._capsule)
                if status not in (0, 2):
                    break
        self._prepared = False
        if status not in (0, 2) and self._c_out is not None:
            self._c_out.flush()
        for k in range(self.n_nodes + 1):
            self._out_get(self._cfg_p, self._dims_p, self._out_p, self._stage[k], self._f_x, self._x_ptrs[k])
        for k in range(self.n_nodes):
            self._out_get(self._cfg_p, self._dims_p, self._out_p, self._stage[k], self._f_u, self._u_ptrs[k])
        # sum() is finite iff every entry is: one reduction instead of two isfinite passes
        ok = status in (0, 2) and math.isfinite(float(self._xs.sum()) + float(self._us.sum()))
        return SolveResult(ok=ok, status=int(status), message=_STATUS.get(int(status), "unknown"),
                           x=self._xs.copy(), u=self._us.copy(), iterations=iterations,
                           time_s=time.perf_counter() - t0)


_STATUS = {0: "success", 1: "failure", 2: "max_iter", 3: "min_step", 4: "qp_failure", 5: "ready"}
