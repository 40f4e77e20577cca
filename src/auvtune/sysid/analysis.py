"""Identifiability and the fit measure: what the data determine, how well a model fits.

What the data can determine (docs/sysid.md): only the effective
masses and inertias ``m - X_udot``, ``I_z - N_rdot``... (m is fixed) and
``W z_b``; sway is never driven directly (eq. 9's Y row is zero), so its
derivatives appear only as ratios to ``m - Y_vdot``; from r and psi alone
``Y_r`` and ``N_v`` appear only as a product; ``M_w`` needs differential
vertical thrust (the diving model's input M). The default free sets are
identifiable; freeing both members of a pair is allowed, and then the
identifiable combination is estimated and reported.

At an estimate, :func:`_analyse` takes the SVD of the weighted Jacobian with
its columns scaled by the parameter magnitudes: singular values below
:data:`RANK_RTOL` of the largest are directions the outputs do not depend on,
named in words; the other parameters get standard errors from the
pseudo-inverse covariance and 95 % intervals with the t quantile
(:func:`interval`), and the model's identifiable combinations get theirs by
the delta method.
"""

from __future__ import annotations

import math

import numpy as np

from ..validation import Integer, check, invalid
from .models import _namespace

#: Singular values below this fraction of the largest count as zero: the
#: central-difference Jacobian is accurate to about 1e-8 relative.
RANK_RTOL = 1e-6
#: Singular values (of the Jacobian in relative changes) at or below this are no direction
#: the data determine, whatever the largest: their inverse squares, 1e200 and more, would
#: overflow the covariance (an absurd log, a parameter with no effect).
S_FLOOR = 1e-100


def fit_percent(y, yhat) -> np.ndarray | float:
    """NRMSE fit in percent, as MATLAB's ``compare``: ``100 (1 - ||y - yhat|| / ||y - mean(y)||)``.

    Per column for 2-D input (one value per output). 100 is a perfect fit, 0 is
    no better than the mean, and it is unbounded below (Table 1's -16.8 %).
    A constant output gives NaN (the measure is undefined).
    """
    y = np.asarray(y, float)
    yh = np.asarray(yhat, float)
    if y.shape != yh.shape:
        raise invalid("yhat.shape", yh.shape, f"{y.shape}, the shape of y")
    num = np.linalg.norm(y - yh, axis=0)
    den = np.linalg.norm(y - y.mean(axis=0), axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(den > 0, 100.0 * (1.0 - num / np.where(den > 0, den, 1.0)), np.nan)
    return float(out) if out.ndim == 0 else out


def fit_by_output(outputs, y, yhat) -> dict:
    """:func:`fit_percent` of each column of ``y`` against ``yhat``, keyed by output name."""
    return dict(zip(outputs, map(float, np.atleast_1d(fit_percent(y, yhat)))))


def interval(value, std_error, tq) -> tuple:
    """The interval ``value -+ tq std_error`` (tq: the t quantile of the confidence level)."""
    return (value - tq * std_error, value + tq * std_error)


def _components(mask_idx, P, tol=1e-4):
    """Connected groups of parameters that share null directions."""
    n = len(mask_idx)
    parent = list(range(n))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a in range(n):
        for b in range(a + 1, n):
            if abs(P[mask_idx[a], mask_idx[b]]) > tol:
                parent[find(a)] = find(b)
    groups = {}
    for a in range(n):
        groups.setdefault(find(a), []).append(mask_idx[a])
    return list(groups.values())


def _analyse(J, r, names, scale, n_theta, model, params_ns, free, lb, ub, z):
    """Rank check, covariance and words for the directions the data do not determine.

    ``J`` is the weighted Jacobian at the optimum, ``scale`` the parameter
    scales: singular values are those of ``J diag(scale)`` (relative changes).
    """
    m, nz = J.shape
    Js = J * scale[None, :]
    colnorm = np.linalg.norm(Js, axis=0)
    U, s, Vt = np.linalg.svd(Js, full_matrices=False)
    smax = s[0] if s.size and s[0] > 0 else 1.0
    rank = int(np.sum(s > max(RANK_RTOL * smax, S_FLOOR)))
    dof = max(m - rank, 1)
    s2 = float(r @ r) / dof
    V = Vt.T
    Vk = V[:, :rank]
    Cs = s2 * (Vk / s[:rank] ** 2) @ Vk.T  # pseudo-inverse covariance, scaled coordinates
    C = Cs * np.outer(scale, scale)
    null = V[:, rank:]
    Pnull = null @ null.T
    involved = np.linalg.norm(null, axis=1) > 1e-4 if null.size else np.zeros(nz, bool)
    se = np.sqrt(np.maximum(np.diag(C), 0.0))
    se[involved] = np.inf
    # stdtrit is what scipy.stats.t.ppf evaluates, without importing scipy.stats (0.4-0.6 s)
    from scipy.special import stdtrit

    tq = float(stdtrit(dof, 0.975))
    messages, directions = [], []
    zero_effect = [j for j in range(nz) if colnorm[j] <= RANK_RTOL * smax]
    for j in zero_effect:
        messages.append(
            f"{names[j]} is not identifiable: it has no effect on the outputs at the estimate "
            "(the inputs never excite it, or the fit ended where it drops out, such as a coupling "
            "pair at zero: check that the experiment drives this axis, try other initial values)"
        )
        directions.append(
            {
                "parameters": [names[j]],
                "direction": {names[j]: 1.0},
                "kind": "no effect",
                "text": messages[-1],
            }
        )
    # identifiable quantities of the model and their uncertainty (delta method)
    combos = {}
    for c in model.combinations:
        vars_free = [v for v in c.variables if v in free]
        if not vars_free:
            continue
        val = c.value(params_ns)
        g = np.zeros(nz)
        for v in vars_free:
            j = free.index(v)
            hj = 1e-6 * max(abs(params_ns[v]), scale[j])
            up, dn = dict(params_ns), dict(params_ns)
            up[v] += hj
            dn[v] -= hj
            g[j] = (c.value(_namespace(up)) - c.value(_namespace(dn))) / (2 * hj)
        gs = g * scale
        leak = np.linalg.norm(null.T @ gs) / max(np.linalg.norm(gs), 1e-300) if null.size else 0.0
        ident = leak < 1e-4
        var = float(g @ C @ g) if ident else np.inf
        sd = math.sqrt(max(var, 0.0)) if ident else math.inf
        combos[c.name] = {
            "estimate": val,
            "std_error": sd,
            "conf_int": interval(val, sd, tq),
            "identifiable": bool(ident),
            "variables": sorted(c.variables),
            "why": c.why,
        }
    cand = [j for j in np.flatnonzero(involved) if j not in zero_effect]
    for grp in _components(cand, Pnull):
        gnames = [names[j] for j in grp]
        sub = null[grp]
        dim = int(np.linalg.matrix_rank(sub, tol=1e-6)) if sub.size else 0
        if len(grp) == 1:
            messages.append(
                f"{gnames[0]} is not identifiable: the outputs do not depend on it "
                "independently of the other parameters"
            )
            directions.append(
                {
                    "parameters": gnames,
                    "direction": {gnames[0]: 1.0},
                    "kind": "null",
                    "text": messages[-1],
                }
            )
            continue
        # the dominant null direction restricted to the group, in parameter units
        u, sv, vt = np.linalg.svd(sub, full_matrices=False)
        d = u[:, 0] * scale[grp]
        d = d / d[np.argmax(np.abs(d))]
        dirtext = ", ".join(f"{n} {x:+.3g}" for n, x in zip(gnames, d))
        related = [
            k for k, v in combos.items() if v["identifiable"] and set(v["variables"]) & set(gnames)
        ]
        why = "; ".join(combos[k]["why"] for k in related)
        text = (
            f"not identifiable: {', '.join(gnames)} cannot be told apart"
            + (f" ({dim} directions)" if dim > 1 else "")
            + f": moving them together ({dirtext}, any multiple) leaves every output unchanged; "
            + (
                f"the data determine only {', '.join(related)} ({why})"
                if related
                else "the data determine only a combination of them"
            )
        )
        messages.append(text)
        directions.append(
            {
                "parameters": gnames,
                "direction": dict(zip(gnames, map(float, d))),
                "kind": "null",
                "dimension": dim,
                "text": text,
            }
        )
    for j in range(min(n_theta, nz)):
        if involved[j] or j in zero_effect:
            continue
        lo, hi = interval(z[j], se[j], tq)
        tol = 1e-9 * max(abs(z[j]), scale[j])
        if (np.isfinite(lb[j]) and z[j] - lb[j] <= tol) or (
            np.isfinite(ub[j]) and ub[j] - z[j] <= tol
        ):
            # an estimate held by a bound: the data would take it further, so neither its
            # interval nor a comparison of it with its standard error says anything
            messages.append(
                f"{names[j]} = {z[j]:.4g} is at its bound: the data pull it beyond, and its "
                "interval is not meaningful"
            )
        elif abs(se[j]) > abs(z[j]) and se[j] > 0:
            messages.append(
                f"{names[j]} is poorly determined: {z[j]:.4g} +- {se[j]:.2g} (95 % interval "
                f"{lo:.3g} .. {hi:.3g}); the data barely excite it"
            )
    ident = {names[j]: bool(not involved[j] and j not in zero_effect) for j in range(nz)}
    return (
        {
            "rank": rank,
            "n_parameters": nz,
            "singular_values": (s / smax).tolist(),
            "condition_number": float(smax / s[rank - 1]) if rank else math.inf,
            "identifiable": ident,
            "directions": directions,
            "messages": messages,
        },
        C,
        se,
        tq,
        s2,
        combos,
        null,
    )


def coloured_covariance(J, r, scale, offsets, ny: int, rank_tol: float = 1e-9):
    """Covariance of the estimates when the residuals are coloured (Newey-West).

    The white-noise covariance ``s^2 (J^T J)^-1`` assumes independent residuals; the
    residuals of an output-error fit to real data are strongly autocorrelated, and then it
    is too small by the factor the correlation time gives. The sandwich
    ``(J^T J)^-1 S (J^T J)^-1`` with ``S`` the Bartlett-weighted sum of the score products
    ``g_t g_(t-l)^T`` (``g_t = J_t^T r_t`` over the outputs of sample t, within each
    experiment) up to ``L`` lags is consistent whatever the residuals' correlation, for
    ``L`` longer than it. ``L`` is four times the first lag at which the residuals'
    autocorrelation (pooled over experiments and outputs) falls below ``2 / sqrt(N)``, at
    most a quarter of the longest experiment (a shorter one sums the lags it has).

    ``offsets``: the residual vector's experiment boundaries (sample-major, ``ny`` outputs
    per sample). Returns the covariance (in the units of ``z``) and ``L``.
    """
    J = np.asarray(J, float)
    r = np.asarray(r, float)
    Js = J * scale[None, :]
    U, s, Vt = np.linalg.svd(Js, full_matrices=False)
    smax = s[0] if s.size and s[0] > 0 else 1.0
    k = int(np.sum(s > max(rank_tol * smax, S_FLOOR)))
    V = Vt.T[:, :k]
    A = (V / s[:k] ** 2) @ V.T
    blocks = [(int(offsets[e]), int(offsets[e + 1])) for e in range(len(offsets) - 1)]
    T_max = max((b - a) // ny for a, b in blocks)
    resid = [r[a:b].reshape(-1, ny) for a, b in blocks]
    L = _bandwidth(resid, max(1, T_max // 4))
    S = np.zeros((Js.shape[1], Js.shape[1]))
    for a, b in blocks:
        T = (b - a) // ny
        G = (Js[a:b] * r[a:b, None]).reshape(T, ny, -1).sum(axis=1)
        S += G.T @ G
        for lag in range(1, min(L, T - 1) + 1):
            M = G[lag:].T @ G[:-lag]
            S += (1.0 - lag / (L + 1.0)) * (M + M.T)
    return (A @ S @ A) * np.outer(scale, scale), L


def _bandwidth(resid: list, cap: int) -> int:
    """Four times the first lag at which the pooled residual autocorrelation is below
    2 / sqrt(N), at most ``cap``."""
    n = sum(x.shape[0] for x in resid)
    band = 2.0 / np.sqrt(n)
    den = sum(float(np.sum((x - x.mean(0)) ** 2)) for x in resid)
    if den <= 0:
        return 1
    for lag in range(1, cap + 1):
        num = sum(
            float(np.sum((x[lag:] - x.mean(0)) * (x[:-lag] - x.mean(0))))
            for x in resid
            if x.shape[0] > lag
        )
        if num / den < band:
            return min(cap, 4 * lag)
    return cap


# ------------------------------------------------------------------ residual analysis
#: The two-sided 99 % quantile of the normal distribution: the bands of :func:`residual_test`.
Z99 = 2.58


def correlation(a: list, b: list, lags: int) -> tuple[np.ndarray, int]:
    """Normalised cross-correlation of two signals pooled over experiments.

    ``r(k) = sum_t a(t) b(t - k) / sqrt(sum a^2 sum b^2)`` for k = -lags..lags (each
    experiment's mean removed, its products only within itself); ``a is b`` gives the
    autocorrelation. Returns r (index ``k + lags``) and the sample count.
    """
    num = np.zeros(2 * lags + 1)
    aa = bb = 0.0
    n = 0
    for x, y in zip(a, b):
        x = np.asarray(x, float) - np.mean(x)
        y = np.asarray(y, float) - np.mean(y)
        aa, bb, n = aa + float(x @ x), bb + float(y @ y), n + len(x)
        for k in range(-min(lags, len(x) - 1), min(lags, len(x) - 1) + 1):
            num[k + lags] += float(x[k:] @ y[: len(y) - k]) if k >= 0 else float(x[:k] @ y[-k:])
    den = math.sqrt(aa * bb)
    return (num / den if den > 0 else num), n


def residual_test(result: dict, lags: int = 25) -> dict:
    """MATLAB's ``resid``: are a simulation's residuals white and independent of the input?

    For each output of a :func:`auvtune.sysid.compare` result: the residual's
    autocorrelation at lags 1..``lags`` against the 99 % band of a white residual,
    ``+-2.58 / sqrt(N)``; and its cross-correlation with each input at lags -lags..lags. A
    correlation with *past* inputs (k >= 1: an input held from sample t - k, which the
    outputs felt) outside its band says the model leaves part of the input's effect
    unexplained (missing dynamics, a delay, a wrong gain). At k <= 0 the input came at or
    after the residual, which it cannot have caused: a feedback loop (a closed-loop log, a
    pilot) makes those, and they are reported, not judged; with feedback the test at k >= 1
    cannot tell a model error from the loop either (``closed_loop``). The cross-correlation's
    band is Bartlett's, ``2.58 sqrt(sum_j rho_e(j) rho_u(j) / N)``, which holds when the
    residual and the input are independent whatever their colour (it is ``2.58 / sqrt(N)``
    for a white residual).

    Returns
    -------
    dict
        Per output: ``autocorrelation`` (the array, lags 0..lags), ``worst``, ``lag``,
        ``band``, ``white``; ``inputs``: per input its ``cross_correlation`` (lags
        -lags..lags), ``worst`` and ``lag`` at k >= 1, ``band``, ``independent``, and
        ``feedback_worst``, ``feedback_lag`` at k <= 0, ``closed_loop`` (feedback outside the
        band).
    """
    lags = check("lags", lags, Integer(lo=1))  # lag 0 of an autocorrelation is always 1
    outs, exps = result["outputs"], result["experiments"]
    inputs = result.get("inputs", [])
    out = {}
    for j, o in enumerate(outs):
        e = [x["measured"][:, j] - x["simulated"][:, j] for x in exps]
        acf2, n = correlation(e, e, lags)
        acf = acf2[lags:]
        k = int(np.argmax(np.abs(acf[1:]))) + 1 if lags > 0 else 0
        band = Z99 / math.sqrt(max(n, 1))
        row = {
            "autocorrelation": acf,
            "worst": float(acf[k]),
            "lag": k,
            "band": band,
            "white": bool(abs(acf[k]) <= band),
            "inputs": {},
        }
        for i, name in enumerate(inputs):
            u = [x["input"][:, i] for x in exps]
            if all(np.ptp(x) == 0 for x in u):
                continue  # an input that never moved says nothing
            ccf, _ = correlation(e, u, lags)
            uacf = correlation(u, u, lags)[0][lags:]
            P = 1.0 + 2.0 * float(acf[1:] @ uacf[1:])
            cb = Z99 * math.sqrt(max(P, 1.0) / max(n, 1))
            # an input held from sample t reaches the outputs from t + 1 on: lag 0 is the
            # controller's answer to the sample it saw, i.e. feedback
            past, fed = ccf[lags + 1 :], ccf[: lags + 1]
            kp = int(np.argmax(np.abs(past))) if lags > 0 else 0
            kf = int(np.argmax(np.abs(fed)))
            row["inputs"][name] = {
                "cross_correlation": ccf,
                "worst": float(past[kp]) if lags > 0 else 0.0,
                "lag": kp + 1,
                "band": cb,
                "independent": bool(lags == 0 or abs(past[kp]) <= cb),
                "feedback_worst": float(fed[kf]),
                "feedback_lag": kf - lags,
                # with feedback the residual's past drives the input, so a correlation at
                # k >= 1 may be the loop's, not the model's (MATLAB says the same of resid)
                "closed_loop": bool(abs(fed[kf]) > cb),
            }
        out[o] = row
    return out
