"""CasADi-native backend: the same NLP (``ocp.py``) solved to convergence by ipopt.

Pure PyPI, no code generation: the reference the RTI solution is tested against, and a fallback
where acados is unavailable. Slower than acados (see docs/benchmarks.md): one full solve per step.

Decision variables are ordered stage-wise (x_0, u_0, x_1, s_1, u_1, ..., x_N, s_N) and constraints
likewise (sparse KKT blocks for ipopt's MUMPS). ipopt is warm-started from the previous primal
and dual solution.
"""
from __future__ import annotations

import time

import casadi as ca
import numpy as np

from .backend import SolveResult
from .dynamics import NU, NX, V
from .ocp import OcpDescription, initial_guess

_IPOPT_OK = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


class CasadiBackend:
    name = "casadi"

    def __init__(self, ocp: OcpDescription) -> None:
        t0 = time.perf_counter()
        self.ocp = ocp
        cfg = ocp.cfg
        n, npar = cfg.nodes, ocp.layout.n
        self.n_nodes = n
        soft = cfg.slack_l1 > 0 or cfg.slack_l2 > 0
        f_disc = ca.Function("F", [ocp.x, ocp.u], [ocp.f_disc])
        y_fn = ca.Function("y", [ocp.x, ocp.u, ocp.p], [ocp.y])
        ye_fn = ca.Function("ye", [ocp.x, ocp.p], [ocp.y_e])
        h_fn = ca.Function("h", [ocp.x, ocp.p], [ocp.h])
        w, we = ca.DM(ocp.w_diag), ca.DM(ocp.w_e_diag)

        # MX graph of calls to the SX stage functions (not expanded): derivatives then come from
        # each stage function's own Jacobian, i.e. one reverse sweep through the network per
        # node, instead of forward sweeps over the whole expanded NLP (~20x slower here).
        sym = ca.MX.sym
        x_init = sym("x_init", NX)
        pars = sym("pars", npar, n + 1)
        xs = [sym(f"x{k}", NX) for k in range(n + 1)]
        us = [sym(f"u{k}", NU) for k in range(n)]
        ss = [sym(f"s{k}", 1) for k in range(n + 1)] if soft else [None] * (n + 1)

        var, lbw, ubw = [], [], []
        big = np.inf
        self._x_idx, self._u_idx = [], []
        offset = 0

        def add(sym, lo, hi):
            nonlocal offset
            var.append(sym)
            lbw.extend(lo)
            ubw.extend(hi)
            idx = np.arange(offset, offset + sym.numel())
            offset += sym.numel()
            return idx

        g, lbg, ubg = [xs[0] - x_init], [0.0] * NX, [0.0] * NX
        cost = 0
        for k in range(n + 1):
            lo, hi = [-big] * NX, [big] * NX
            if k > 0:
                v_end = cfg.terminal_speed_max if cfg.terminal_braking else cfg.v_max
                lo[V], hi[V] = 0.0, (v_end if k == n else cfg.v_max)
            self._x_idx.append(add(xs[k], lo, hi))
            if k > 0 and soft:
                add(ss[k], [0.0], [big])
            pk = pars[:, k]
            scale = ocp.dt if k < n else 1.0
            if k < n:
                self._u_idx.append(add(us[k], ocp.u_min.tolist(), ocp.u_max.tolist()))
                r = y_fn(xs[k], us[k], pk)
                if k == 0:  # x_0 fixed: only the input term varies (as in acados' LINEAR_LS)
                    r, wk = r[ocp.u_slice], w[ocp.u_slice]
                else:
                    wk = w
                cost = cost + ocp.dt * 0.5 * ca.dot(r * wk, r)
            else:
                r = ye_fn(xs[k], pk)
                cost = cost + 0.5 * ca.dot(r * we, r)
            if k > 0:
                # The avoidance constraint on nodes 1..N (node 0 is fixed by x_0, see ocp.py).
                hk = h_fn(xs[k], pk)
                if soft:
                    hk = hk - ss[k]
                    cost = cost + scale * (cfg.slack_l1 * ss[k] + 0.5 * cfg.slack_l2 * ss[k] ** 2)
                g.append(hk)
                lbg.append(-big)
                ubg.append(cfg.collision_bound)
            if k < n:
                g.append(xs[k + 1] - f_disc(xs[k], us[k]))
                lbg.extend([0.0] * NX)
                ubg.extend([0.0] * NX)

        nlp = {"x": ca.vertcat(*var), "p": ca.vertcat(x_init, ca.vec(pars)), "f": cost,
               "g": ca.vertcat(*g)}
        opts = {"print_time": False, "ipopt": {
            "print_level": 0, "sb": "yes", "tol": 1e-9, "max_iter": cfg.casadi_max_iter,
            "warm_start_init_point": "yes", "mu_init": 1e-3,
            "hessian_approximation": cfg.casadi_hessian}}
        self.solver = ca.nlpsol("nmpc", cfg.casadi_solver, nlp, opts)
        self._lbw, self._ubw = np.array(lbw), np.array(ubw)
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)
        self.n_w = offset
        self._w = None
        self._lam_g = None
        self._lam_x = None
        self.build_s = time.perf_counter() - t0

    def reset(self) -> None:
        self._w = self._lam_g = self._lam_x = None

    def _guess_from(self, xs: np.ndarray, us: np.ndarray) -> np.ndarray:
        w0 = np.zeros(self.n_w)
        for k, idx in enumerate(self._x_idx):
            w0[idx] = xs[k]
        for k, idx in enumerate(self._u_idx):
            w0[idx] = us[k]
        return w0

    def set_guess(self, xs: np.ndarray, us: np.ndarray) -> None:
        self._w = self._guess_from(xs, us)
        self._lam_g = self._lam_x = None

    def solve(self, x0: np.ndarray, params: np.ndarray) -> SolveResult:
        t0 = time.perf_counter()
        if self._w is None:
            self.set_guess(*initial_guess(x0, self.n_nodes))
        w0 = self._w.copy()
        w0[self._x_idx[0]] = x0
        # params (N+1, n_p) row-major == vec(pars) (CasADi is column-major, one column per node)
        args = {"x0": w0, "p": np.concatenate([x0, params.reshape(-1)]),
                "lbx": self._lbw, "ubx": self._ubw, "lbg": self._lbg, "ubg": self._ubg}
        if self._lam_g is not None:
            args["lam_g0"], args["lam_x0"] = self._lam_g, self._lam_x
        sol = self.solver(**args)
        stats = self.solver.stats()
        w = np.asarray(sol["x"]).reshape(-1)
        xs = np.array([w[idx] for idx in self._x_idx])
        us = np.array([w[idx] for idx in self._u_idx])
        ok = bool(stats.get("success", False)) or stats.get("return_status") in _IPOPT_OK
        if ok and np.all(np.isfinite(w)):
            self._w = w
            self._lam_g = np.asarray(sol["lam_g"]).reshape(-1)
            self._lam_x = np.asarray(sol["lam_x"]).reshape(-1)
        return SolveResult(ok=ok, status=0 if ok else 1, message=str(stats.get("return_status", "")),
                           x=xs, u=us, iterations=int(stats.get("iter_count", 0)),
                           time_s=time.perf_counter() - t0)
