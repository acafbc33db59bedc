"""Whether to use a calibration: stated criteria, each a statistical test (issue 11).

A calibration can look good in-sample and be wrong on the machine. Each
criterion here is a small pure function of numbers a calibration produced; it
returns the :class:`Reason` it finds (or none). :func:`decide` ranks them into a
:class:`Verdict`: ``ok`` (nothing found), ``check`` (use with care, and do what
the reasons say first) or ``do-not-use``.

The tests:

- in-sample fit: the whitened residual sum of squares against the chi-square
  distribution with the degrees of freedom the rank leaves;
- held-out against predicted: n (achieved RMS / predicted RMS)^2 is chi-square
  with n degrees of freedom when the prediction is right;
- estimates far out in their prior: |value| / prior std beyond 3;
- residual structure: held-out residuals regressed on the attitude rate
  (latency), on time within a run (drift), on the run (heading changes), with
  an F test; a latency is estimated by a one-parameter fit;
- the design's predicted accuracy against the accuracy asked for;
- the absolute frame uncertainty left by the sensor model.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

# The tail probabilities are scipy.special's, which scipy.stats' chi2/norm/f.sf call:
# the same numbers without importing scipy.stats (~0.4 s at every start, issue 13);
# imported in the functions that use them, so that importing this module (for
# DEFAULT_TARGET_DEG, by the CLI before it forks its figure workers) loads no scipy.

__all__ = ["LEVELS", "Reason", "Verdict", "decide", "fit_reason", "heldout_reason",
           "prior_reason", "structure_reasons", "latency_fit", "latency_score",
           "latency_reason", "design_reason", "frame_reason", "DEFAULT_TARGET_DEG", "SIGNIFICANCE"]

#: Verdict levels, most severe last; reasons also use ``info`` (does not change the verdict).
LEVELS = ("ok", "check", "do-not-use")
_RANK = {"info": 0, "ok": 0, "check": 1, "do-not-use": 2}
#: Accuracy the user asks for when they do not say (deg, per axis RMS).
DEFAULT_TARGET_DEG = 0.01
#: p-value below which a test counts as failed. Small, because a verdict runs several
#: tests and a false alarm costs the user a re-measurement.
SIGNIFICANCE = 1e-3


@dataclass(frozen=True)
class Reason:
    """One finding of one criterion.

    Attributes
    ----------
    level : {"info", "check", "do-not-use"}
    code : str
        Stable identifier of the criterion (``fit``, ``heldout``, ``prior``,
        ``latency``, ``drift``, ``heading``, ``design``, ``frame``, ...).
    text : str
        One line: what was found, with its numbers.
    action : str
        What to do about it.
    value : float
        The criterion's headline number (a ratio, a p-value, ms, deg), for machines.
    """

    level: str
    code: str
    text: str
    action: str = ""
    value: float = math.nan

    def line(self) -> str:
        return f"{self.text}; {self.action}" if self.action else self.text

    def to_dict(self) -> dict:
        return {"level": self.level, "code": self.code, "text": self.text,
                "action": self.action, "value": _finite_or_none(self.value)}


@dataclass(frozen=True)
class Verdict:
    """The ranked outcome of all criteria.

    Attributes
    ----------
    level : {"ok", "check", "do-not-use"}
    reasons : tuple of Reason
        Most severe first (``info`` reasons last).
    target_deg : float
        The accuracy asked for (per axis RMS, deg).
    """

    level: str
    reasons: tuple[Reason, ...] = field(default=())
    target_deg: float = DEFAULT_TARGET_DEG

    def headline(self) -> str:
        """The first line of the console and the report."""
        worst = [r for r in self.reasons if r.level != "info"]
        if not worst:
            return f"verdict: {self.level}: no criterion found a problem"
        return f"verdict: {self.level}: {worst[0].text}"

    def to_dict(self) -> dict:
        return {"verdict": self.level, "target_deg": self.target_deg,
                "reasons": [r.line() for r in self.reasons if r.level != "info"],
                "findings": [r.to_dict() for r in self.reasons]}


def _finite_or_none(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def decide(reasons: Sequence[Reason | None], target_deg: float = DEFAULT_TARGET_DEG) -> Verdict:
    """Rank the findings (``None`` entries are criteria that found nothing)."""
    found = sorted((r for r in reasons if r is not None), key=lambda r: -_RANK[r.level])
    level = max((r.level for r in found), key=lambda v: _RANK[v], default="ok")
    return Verdict("ok" if level == "info" else level, tuple(found), target_deg)


# ----------------------------------------------------------------------------------------
# criteria


def fit_reason(chi2: float, n_residuals: int, n_determined: float, noise_deg: float, *,
               poor: float = 10.0, unusable: float = 100.0) -> Reason | None:
    """In-sample residuals against the noise (chi-square test).

    Parameters
    ----------
    chi2 : float
        Sum of squared whitened residuals of the data (2 x cost).
    n_residuals : int
        Scalar residuals.
    n_determined : float
        Parameters the data determine (the rank, sensor parameters included); with
        priors the effective number sum s^2 / (1 + s^2) over the singular values of the
        whitened, prior-scaled Jacobian (the trace of the hat matrix), which may be
        fractional.
    noise_deg : float
        The noise the residuals were whitened with, deg.
    poor, unusable : float
        RMS ratios (residual RMS / noise) above which the fit is ``do-not-use``;
        ``unusable`` is where hipcal withholds the model altogether.
    """
    from scipy import special

    dof = n_residuals - n_determined
    if dof <= 0.5:
        return Reason("check", "fit", f"the data leave no degrees of freedom to test the fit "
                      f"({n_residuals} scalar measurements, {n_determined:.4g} determined "
                      "combinations)", "measure more poses (hipcal plan)")
    p = float(special.chdtrc(dof, chi2))
    ratio = math.sqrt(chi2 / dof)
    what = (f"in-sample residual {ratio:.3g} times the assumed noise of {noise_deg:.3g} deg "
            f"(chi-square {chi2:.4g} on {dof:.4g} degrees of freedom, p = {p:.2g})")
    if ratio > poor:
        return Reason("do-not-use", "fit", "the model does not explain the data: " + what,
                      "check units, columns and the machine file, model the sensors "
                      "(--sensor imu, imu+latency), or give the real noise (--noise-deg)",
                      ratio)
    if p < SIGNIFICANCE and ratio > 1.5:
        return Reason("check", "fit", what,
                      "something the model leaves out is in the data (sensor latency, "
                      "mounts, drift) or the noise is larger than assumed; see the other "
                      "findings", ratio)
    return None


def heldout_reason(achieved_rms: np.ndarray, predicted_rms: np.ndarray, n: np.ndarray
                   ) -> Reason | None:
    """Held-out accuracy against the accuracy the design predicted for those poses.

    Parameters
    ----------
    achieved_rms, predicted_rms : ndarray, shape (P, 3)
        Held-out RMS per platform and axis (deg): achieved, and predicted from the
        linearised posterior plus the measurement noise.
    n : ndarray of int, shape (P,)
        Held-out groups per platform.

    Under a right prediction, n (achieved / predicted)^2 is chi-square with n
    degrees of freedom (per platform and axis); the smallest p-value, with a
    Bonferroni factor for the axes tested, decides.
    """
    from scipy import special

    a = np.asarray(achieved_rms, dtype=float)
    p_ = np.asarray(predicted_rms, dtype=float)
    n = np.broadcast_to(np.asarray(n, dtype=float)[:, None], a.shape)
    ok = np.isfinite(a) & np.isfinite(p_) & (p_ > 0) & (n > 0)
    if not ok.any():
        return None
    ratio = np.where(ok, a / np.where(ok, p_, 1.0), np.nan)
    pv = np.where(ok, special.chdtrc(np.maximum(n, 1), n * ratio**2), 1.0)
    pv = np.minimum(pv * ok.sum(), 1.0)
    k = np.unravel_index(np.argmin(np.where(ok, pv, np.inf)), a.shape)
    worst = float(np.nanmax(ratio))
    if pv[k] >= SIGNIFICANCE:
        return None
    axis = ("alpha", "beta", "gamma")[k[1]]
    text = (f"held-out accuracy {worst:.3g} times what the design predicts (platform "
            f"{k[0] + 1} {axis}: {a[k]:.4f} deg achieved, {p_[k]:.4f} deg predicted, p = "
            f"{pv[k]:.2g})")
    level = "do-not-use" if worst > 10.0 else "check"
    return Reason(level, "heldout", text,
                  "the model misses poses it was not fitted to: something it leaves out is in "
                  "the data (see the other findings); do not trust the predicted accuracy",
                  worst)


def prior_reason(names: Sequence[str], values: np.ndarray, prior_std: np.ndarray, *,
                 limit: float = 3.0, shown: int = 3) -> Reason | None:
    """Estimates far out in their prior: the priors may be too tight for this machine.

    ``values`` and ``prior_std`` in the same units (mm or rad), shape (P,). Under the
    prior, |value| > 3 sigma happens for 0.27 % of the parameters: one in 123 is
    expected by chance, two or more, or any beyond 5 sigma, are not.
    """
    from scipy import special

    z = np.abs(np.asarray(values, dtype=float)) / np.asarray(prior_std, dtype=float)
    far = np.flatnonzero(z > limit)
    expected = len(names) * 2 * special.ndtr(-limit)
    if far.size == 0 or (far.size <= max(1.0, expected) and z.max() <= 5.0):
        return None
    order = far[np.argsort(-z[far])]
    listed = ", ".join(f"{names[i]} {z[i]:.1f} sigma" for i in order[:shown])
    more = f" and {far.size - shown} more" if far.size > shown else ""
    return Reason("check", "prior",
                  f"{far.size} estimates lie beyond {limit:g} prior sigma ({listed}{more}): "
                  "the priors are too tight for this machine, so the estimate and its error "
                  "bars are pulled towards zero",
                  "re-run with --priors fit (prior scales from the data) or widen [priors] "
                  "in the machine file", float(z.max()))


def latency_fit(residual_rad: np.ndarray, rate_rad_s: np.ndarray) -> tuple[float, float]:
    """One-parameter fit residual = -tau * rate: tau and its std, s.

    Parameters
    ----------
    residual_rad : ndarray, shape (M, 3)
        Measured minus model attitude (rotation vector or Euler differences), rad.
    rate_rad_s : ndarray, shape (M, 3)
        The attitude rate at each row in the same coordinates, rad/s.
    """
    r = np.asarray(residual_rad, dtype=float).ravel()
    w = np.asarray(rate_rad_s, dtype=float).ravel()
    ok = np.isfinite(r) & np.isfinite(w)
    r, w = r[ok], w[ok]
    ww = float(w @ w)
    if ww == 0.0 or r.size < 3:
        return math.nan, math.nan
    tau = -float(w @ r) / ww
    s2 = float(np.sum((r + tau * w) ** 2)) / max(r.size - 1, 1)
    return tau, math.sqrt(s2 / ww)


def latency_score(residual: np.ndarray, direction: np.ndarray, design: np.ndarray,
                  dof: float) -> tuple[float, float, float]:
    """Would a sensor latency tau, added to the fitted model, explain the residuals?

    A score (Lagrange-multiplier) test on the linearised least-squares problem the
    estimate solved: ``residual`` (M,) are its whitened residuals (data and prior
    rows), ``design`` (M, n) its Jacobian at the estimate, ``direction`` (M,) the
    derivative of the residuals with respect to tau (s^-1; 0 on the prior rows). The
    latency is fitted together with a re-fit of every parameter: only the part of
    ``direction`` the parameters cannot mimic counts (a model can absorb a latency
    along one gait cycle into its geometry).

    Returns
    -------
    tau : float
        Estimated latency, s.
    tau_std : float
        Its std, s (the noise scaled by the remaining residual when that is larger).
    p : float
        p-value of the F test (1 and ``dof - 1`` degrees of freedom).
    """
    from scipy import special

    r = np.asarray(residual, dtype=float)
    c = np.asarray(direction, dtype=float)
    a = np.asarray(design, dtype=float)
    coef, *_ = np.linalg.lstsq(a, c, rcond=None)
    c_perp = c - a @ coef
    cc = float(c_perp @ c_perp)
    if not cc > 1e-12 * float(c @ c) or dof <= 1.5:     # the parameters mimic it fully
        return math.nan, math.nan, 1.0
    tau = -float(c_perp @ r) / cc
    drop = cc * tau ** 2
    rest = max(float(r @ r) - drop, 0.0)
    s2 = max(rest / (dof - 1.0), 1.0)
    f = drop / s2
    return tau, math.sqrt(s2 / cc), float(special.fdtrc(1, dof - 1.0, f))


def latency_reason(tau: float, tau_std: float, p: float, *, min_ms: float = 0.5
                   ) -> Reason | None:
    """The :func:`latency_score` finding: a latency significant and above ``min_ms``."""
    if not (math.isfinite(tau) and p < SIGNIFICANCE and abs(tau) > 3 * tau_std
            and abs(tau) * 1e3 >= min_ms):
        return None
    return Reason("check", "latency",
                  f"latency suspected: a sensor delay of {1e3 * tau:.2g} ms +- "
                  f"{1e3 * tau_std:.1g} ms, fitted with the model, explains the residuals "
                  f"(p = {p:.2g}); the geometry absorbs the rest and the compensated machine "
                  "is worse than the fit says",
                  "calibrate with --sensor imu+latency (module velocities in the dataset), "
                  "or measure at rest", 1e3 * tau)


def _f_test(r: np.ndarray, x: np.ndarray) -> tuple[float, float]:
    """F test of regressors ``x`` (M, k) on residuals ``r`` (M,): (p-value, R^2)."""
    from scipy import special

    m, k = x.shape
    if m <= k + 1:
        return 1.0, 0.0
    coef, *_ = np.linalg.lstsq(x, r, rcond=None)
    rss1 = float(np.sum((r - x @ coef) ** 2))
    rss0 = float(r @ r)
    if rss0 == 0.0:
        return 1.0, 0.0
    if rss1 <= 0.0:
        return 0.0, 1.0
    f = ((rss0 - rss1) / k) / (rss1 / (m - k))
    return float(special.fdtrc(k, m - k, f)), 1.0 - rss1 / rss0


def structure_reasons(residual_deg: np.ndarray, *, rate_deg_s: np.ndarray | None = None,
                      t_s: np.ndarray | None = None, run: np.ndarray | None = None
                      ) -> list[Reason]:
    """Residual structure that points to something the model leaves out.

    Parameters
    ----------
    residual_deg : ndarray, shape (M, 3)
        Measured minus model attitudes at held-out poses (one platform's rows), deg.
    rate_deg_s : ndarray, shape (M, 3), optional
        The platform's attitude rate at each row (from the module velocities), deg/s.
        Residuals proportional to it are the signature of a sensor latency.
    t_s : ndarray, shape (M,), optional
        Time of each row; a trend within a run is the signature of heading drift.
    run : ndarray of int, shape (M,), optional
        Run of each row; per-run offsets in gamma are the signature of heading changes.
    """
    r = np.asarray(residual_deg, dtype=float)
    ok = np.isfinite(r).all(axis=1)
    out: list[Reason] = []
    if ok.sum() < 4:
        return out
    if rate_deg_s is not None:
        w = np.asarray(rate_deg_s, dtype=float)
        sel = ok & np.isfinite(w).all(axis=1)
        if np.abs(w[sel]).max(initial=0.0) > 0:
            p, r2 = _f_test(r[sel].ravel(), w[sel].reshape(-1, 1))
            tau, tau_std = latency_fit(r[sel], w[sel])
            if p < SIGNIFICANCE and abs(tau) > 3 * tau_std:
                out.append(Reason(
                    "check", "latency",
                    f"latency suspected: the residuals follow the attitude rate, as a sensor "
                    f"delay of {1e3 * tau:.2g} ms +- {1e3 * tau_std:.1g} ms would make them "
                    f"(explains {100 * r2:.0f} % of the residual variance, p = {p:.2g})",
                    "calibrate with --sensor imu+latency (module velocities in the dataset), "
                    "or measure at rest", 1e3 * tau))
    if t_s is not None and run is not None:
        t = np.asarray(t_s, dtype=float)
        runs = np.asarray(run)
        sel = ok & np.isfinite(t)
        u = np.unique(runs[sel])
        if u.size and sel.sum() > 2 * u.size + 2:
            # gamma (heading) residual: one offset per run, then a slope per run
            base = (runs[sel][:, None] == u[None]).astype(float)
            slope = base * (t[sel] - t[sel].mean())[:, None]
            g = r[sel, 2] - base @ np.linalg.lstsq(base, r[sel, 2], rcond=None)[0]
            p, r2 = _f_test(g, slope)
            if p < SIGNIFICANCE:
                out.append(Reason(
                    "check", "drift",
                    f"the flexion residuals drift with time within a run (explains "
                    f"{100 * r2:.0f} % of what per-run offsets leave, p = {p:.2g})",
                    "calibrate with --sensor imu+drift", r2))
            if u.size > 1:
                p, r2 = _f_test(r[sel, 2] - r[sel, 2].mean(), base[:, 1:] - base[:, 1:].mean(0))
                if p < SIGNIFICANCE:
                    out.append(Reason(
                        "check", "heading",
                        f"the flexion residuals differ between runs (explains {100 * r2:.0f} % "
                        f"of their variance, p = {p:.2g}): the IMU heading changed between runs",
                        "calibrate with --sensor imu (a heading per run)", r2))
    return out


def design_reason(predicted_rms_deg: np.ndarray, target_deg: float, where: str) -> Reason | None:
    """The design's predicted compensated accuracy against the accuracy asked for.

    ``predicted_rms_deg`` (3,) per axis (deg) over the evaluation set named ``where``.
    """
    worst = float(np.nanmax(predicted_rms_deg))
    if not math.isfinite(worst) or worst <= target_deg:
        return None
    axis = ("alpha", "beta", "gamma")[int(np.nanargmax(predicted_rms_deg))]
    return Reason("check", "design",
                  f"this pose set predicts {worst:.3g} deg RMS ({axis}) over the {where}, above "
                  f"the target of {target_deg:g} deg",
                  "measure a planned pose set (hipcal plan --groups N) or more poses", worst)


def frame_reason(frame_std_deg: np.ndarray, has_reference: np.ndarray, target_deg: float
                 ) -> Reason | None:
    """The absolute platform frame left uncertain by IMU data without reference rows.

    ``frame_std_deg`` (P, 3) deg, ``has_reference`` (P,) bool.
    """
    f = np.asarray(frame_std_deg, dtype=float)
    bad = [j for j in range(f.shape[0]) if not has_reference[j] and np.nanmax(f[j]) > target_deg]
    if not bad:
        return None
    worst = max(float(np.nanmax(f[j])) for j in bad)
    plats = ", ".join(str(j + 1) for j in bad)
    return Reason("check", "frame",
                  f"platform {plats}: IMU data alone leave the absolute platform frame "
                  f"uncertain by up to {worst:.3g} deg (1 sigma), above the target of "
                  f"{target_deg:g} deg",
                  "add one reference row per platform at the home pose (reference = 1, "
                  "sigma_deg 0.01)", worst)
