"""Estimation of the error parameters (SPEC §7.4): a table of methods with one signature.

Every method is a function ``fit(setup: FitSetup) -> Estimate``, registered with
what the rest of hipcal needs to know about it (a :class:`Method`) in
:data:`ESTIMATORS`; :func:`estimate` checks the request, builds the
:class:`FitSetup` (data, noise, identifiability, sensor layout, start) and calls
the method. Like ``scipy.optimize.OptimizeResult``, an :class:`Estimate` that did
not converge is a result with ``success`` False and a message; bad requests and
data no model can reach raise :class:`~hipcal.errors.InputError`.

Built-in methods:

- ``map``: all parameters with Gaussian priors appended as residuals eps / sigma_p
  (the only method that also estimates sensor parameters, SPEC §7.7).
- ``base``: only the base parameter set, others held at 0, no prior.
- ``paper``: the paper's damped Gauss-Newton (Eq. 20) over all parameters.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from hipcal.data import Dataset
from hipcal.errors import InputError, check_noise_deg
from hipcal.identify import (
    DEFAULT_NOISE_DEG,
    Identifiability,
    Residuals,
    attitude_residuals,
    identifiability,
    structural_rank,
)
from hipcal.kinematics import fk_jacobian, forward_kinematics, inverse_kinematics, many_small_calls
from hipcal.machine import Machine
from hipcal.names import parameter_names
from hipcal.params import ErrorParameters, prior_std
from hipcal.registry import Registry
from hipcal.sensor import SensorLayout, SensorModel, sensor_layout, sensor_model

log = logging.getLogger(__name__)

__all__ = ["Estimate", "FitSetup", "ScaledProblem", "Method", "ESTIMATORS", "METHODS",
           "register_estimator", "estimator", "estimate", "frame_uncertainty", "fit_map",
           "fit_base", "fit_paper", "BASE_CONDITION_WARNING"]

#: Condition number of the identifiable part above which `base` amplifies noise.
BASE_CONDITION_WARNING = 1e5


@dataclass(frozen=True)
class Estimate:
    """Result of :func:`estimate`, in the manner of ``scipy.optimize.OptimizeResult``.

    Attributes
    ----------
    errors : ErrorParameters
        Estimated error vector (mm, rad); parameters a method does not estimate are 0.
    std : ndarray, shape (P,)
        Posterior std (Gauss-Newton covariance), mm / rad; 0 for fixed parameters.
    method : str
    estimated : ndarray of bool, shape (P,)
        Parameters the method adjusted.
    identifiability : Identifiability
        At the nominal machine, on this dataset.
    success : bool
        False when the solve did not converge (then ``message`` says why; the values
        are where it stopped).
    status : int
        ``scipy.optimize.least_squares`` status (the paper method: 1 = ran its
        iterations, -1 = diverged); > 0 on success.
    message : str
    iterations : int
        Jacobian evaluations (Gauss-Newton iterations).
    nfev : int
    cost : float
        Half the sum of squared whitened residuals (data part only).
    prior_cost : float
        Half the sum of squared prior residuals (methods with priors, else 0).
    n_residuals : int
    noise : float
        Attitude std of one row used for whitening, rad.
    warnings : tuple of str
    sensor : SensorLayout or None
        The sensor model's parameter layout (SPEC §7.7).
    sensor_values, sensor_std : ndarray, shape (Q,) or None
        Estimated sensor parameters and their posterior std (rad, rad/s); nuisance
        parameters, never used for compensation.
    covariance : ndarray, shape (P, P) or None
        Posterior covariance of the machine parameters (mm, rad).
    residuals : Residuals or None
        The residuals and Jacobian at the estimate (whitened; ideal-sensor machine
        columns unscaled), as the solver last evaluated them; reused by the linearised
        cross-validation (:mod:`hipcal.validate`). None when not kept.
    """

    errors: ErrorParameters
    std: np.ndarray
    method: str
    estimated: np.ndarray
    identifiability: Identifiability
    success: bool
    status: int
    message: str
    iterations: int
    nfev: int
    cost: float
    prior_cost: float
    n_residuals: int
    noise: float
    warnings: tuple[str, ...] = ()
    sensor: SensorLayout | None = None
    sensor_values: np.ndarray | None = None
    sensor_std: np.ndarray | None = None
    covariance: np.ndarray | None = None
    residuals: Residuals | None = field(default=None, repr=False, compare=False)

    @property
    def names(self) -> tuple[str, ...]:
        return self.errors.names

    def sensor_dict(self) -> dict[str, float]:
        """Estimated sensor parameters by name (rad, rad/s); empty for ideal sensors."""
        if self.sensor is None or self.sensor_values is None:
            return {}
        return dict(zip(self.sensor.names, map(float, self.sensor_values), strict=True))

    @property
    def sensor_kind(self) -> str:
        return self.sensor.kind if self.sensor is not None else "ideal"

    @property
    def sensor_model(self) -> SensorModel:
        return self.sensor.model if self.sensor is not None else sensor_model("ideal")


# ----------------------------------------------------------------------------------------
# what every method gets


@dataclass(frozen=True, eq=False)
class FitSetup:
    """One estimation request, checked: what every method's ``fit`` is given.

    Attributes
    ----------
    method : str
        Name of the method being run (recorded in the :class:`Estimate`).
    machine : Machine
    dataset : Dataset
    noise : float
        Attitude std of one row where the dataset gives none, rad.
    identifiability : Identifiability
        Of the dataset at the nominal machine (or the caller's).
    sensor : SensorLayout
        The sensor model's parameters on this dataset (size 0 for ideal sensors).
    start : ndarray, shape (n,)
        Starting machine errors in prior-scaled units eps / sigma_p.
    tol : float
        Convergence tolerance (``xtol``, ``ftol``, ``gtol`` of ``least_squares``).
    max_nfev : int
        Most residual evaluations a solver may use.
    covariance : bool
        Compute the posterior covariance.
    fix_machine : bool
        Hold the machine at ``start`` and estimate the sensor parameters only.
    options : mapping
        The method's own options (:attr:`Method.options`, defaults filled in).
    prior_mean : ndarray, shape (n,) or None
        Mean of the machine-error prior in prior-scaled units (None: 0, the nominal
        machine); a previous model's errors when recalibrating from it.
    nominal : Residuals or None
        :func:`hipcal.identify.attitude_residuals` of the dataset at the nominal machine
        (ideal sensors, this noise), when the caller has them: the first evaluation of a
        problem started there reuses them instead of building the same Jacobian again.
    """

    method: str
    machine: Machine
    dataset: Dataset
    noise: float
    identifiability: Identifiability
    sensor: SensorLayout
    start: np.ndarray
    tol: float
    max_nfev: int
    covariance: bool
    fix_machine: bool
    options: Mapping[str, object]
    prior_mean: np.ndarray | None = None
    nominal: Residuals | None = None

    @property
    def names(self) -> tuple[str, ...]:
        return parameter_names(self.machine.n_platforms)

    @property
    def prior_std(self) -> np.ndarray:
        return prior_std(self.machine, self.names)

    def problem(self, free: np.ndarray, *, prior: bool,
                start: np.ndarray | None = None) -> ScaledProblem:
        """The residuals in scaled variables with the parameters ``free`` (n,) adjusted,
        the others held at ``start`` (default :attr:`start`); ``prior`` appends the
        prior residuals eps / sigma_p."""
        return ScaledProblem(self, np.asarray(free, dtype=bool), prior,
                             self.start if start is None else np.asarray(start, dtype=float))

    def result(self, problem: ScaledProblem, x: np.ndarray, *, success: bool, status: int,
               message: str, nfev: int, covariance: np.ndarray | None,
               warnings: tuple[str, ...] | list[str] = ()) -> Estimate:
        """The :class:`Estimate` at scaled variables ``x`` of ``problem``, with the
        covariance of ``x`` (scaled units, or None)."""
        sp, free, nf = self.prior_std, problem.free, problem.nf
        names = self.names
        res = problem.evaluate(x)
        r = res.r
        std = np.zeros(len(names))
        scale = np.concatenate([sp[free], self.sensor.scale])
        if covariance is not None:
            full_std = np.sqrt(np.clip(np.diag(covariance), 0.0, None)) * scale
            std[free] = full_std[:nf]
            cov_eps = np.zeros((len(names), len(names)))
            cov_eps[np.ix_(free, free)] = covariance[:nf, :nf] * np.outer(sp[free], sp[free])
        else:
            full_std = np.full(scale.size, np.nan)
            std[free] = np.nan
            cov_eps = None
        return Estimate(
            errors=problem.errors(x), std=std, method=self.method, estimated=free,
            identifiability=self.identifiability, success=bool(success), status=int(status),
            message=str(message), iterations=problem.njev, nfev=int(nfev),
            cost=float(0.5 * r @ r),
            prior_cost=(float(0.5 * np.sum((x[:nf] - problem.mean) ** 2)) if problem.prior
                        else 0.0),
            n_residuals=int(r.size), noise=self.noise, warnings=tuple(warnings),
            sensor=self.sensor, sensor_values=problem.sensor_values(x),
            sensor_std=full_std[nf:], covariance=cov_eps,
            residuals=res if res.jac is not None else None)


class ScaledProblem:
    """Residuals in scaled variables, one FK per distinct x.

    x = [eps_free / sigma_prior, sensor / sensor scale]; prior residuals are x
    itself (``prior``) and the sensor parameters that have a finite prior.

    Attributes
    ----------
    x0 : ndarray
        The start: the free machine errors of ``start`` and the sensor model's
        start values (:meth:`hipcal.sensor.SensorModel.initial`).
    njev : int
        Jacobian evaluations so far.
    """

    def __init__(self, setup: FitSetup, free: np.ndarray, prior: bool,
                 start: np.ndarray) -> None:
        self.setup, self.free, self.prior = setup, free, prior
        self.names = setup.names
        self.sp = setup.prior_std
        self.x_full = start.copy()
        self.layout = setup.sensor
        self.nq = self.layout.size
        self.sn = self.layout.scale
        self.sensor_prior = np.isfinite(self.layout.prior)
        self.nf = int(free.sum())
        self.mean = (np.zeros(self.nf) if setup.prior_mean is None
                     else np.asarray(setup.prior_mean, dtype=float)[free])
        self._key: bytes | None = None
        self._good: tuple[bytes, Residuals] | None = None
        self._guess: np.ndarray | None = None
        self._failure: InputError | None = None
        self.njev = 0
        self.x0 = np.concatenate([self.x_full[free], self._sensor_start()])
        if setup.nominal is not None and not self.nq and not self.x_full.any():
            # Started at the nominal machine: its residuals are the caller's, not rebuilt.
            self._key, self._res = self.x0.tobytes(), setup.nominal
            self._good, self._guess = (self._key, self._res), setup.nominal.predicted

    def _sensor_start(self) -> np.ndarray:
        if not self.nq:
            return np.zeros(0)
        # FK from home, not from the readings: a reading with a heading offset is a
        # guess from which Newton can land on another assembly of the machine.
        ds, start = self.setup.dataset, ErrorParameters(self.names, self.x_full * self.sp)
        pred = np.full(ds.attitudes.shape, np.nan)
        for j in range(ds.n_platforms):
            sel = ds.measured[:, j]
            if sel.any():
                pred[sel, j] = forward_kinematics(self.setup.machine, start, ds.modules_mm[sel],
                                                  platform=j + 1, check_sizes=False).attitudes
        return self.layout.model.initial(self.layout, ds, pred) / self.sn

    def errors(self, x: np.ndarray) -> ErrorParameters:
        full = self.x_full.copy()
        full[self.free] = x[: self.nf]
        return ErrorParameters(self.names, full * self.sp)

    def sensor_values(self, x: np.ndarray) -> np.ndarray:
        return x[self.nf:] * self.sn

    def evaluate(self, x: np.ndarray) -> Residuals:
        """Residuals (and Jacobian) at x; a model that cannot be assembled there gives
        huge residuals and no Jacobian."""
        key = x.tobytes()
        if key != self._key and self._good is not None and key == self._good[0]:
            # Back at the last point that could be evaluated (the solver's iterate after a
            # rejected trial): its residuals, not a new FK from another start.
            self._key, self._res = self._good
        if key != self._key:
            ds = self.setup.dataset
            try:
                self._res = attitude_residuals(
                    self.setup.machine, self.errors(x), ds, noise=self.setup.noise,
                    guess=self._guess, sensor=self.layout, sensor_values=self.sensor_values(x))
                self._guess = self._res.predicted
                self._good = (key, self._res)
            except InputError as exc:
                # A trial step so large that the model cannot be assembled: a huge
                # residual makes the trust-region solver reject the step and shrink.
                m = 3 * int(ds.measured.sum())
                self._res = Residuals(np.full(m, 1e6), None, np.full_like(ds.attitudes, np.nan),
                                      np.zeros((m, 3), dtype=int))
                self._failure = exc
            self._key = key
        return self._res

    def fun(self, x: np.ndarray) -> np.ndarray:
        parts = [self.evaluate(x).r]
        if self.prior:
            parts.append(x[: self.nf] - self.mean)
        if self.nq:
            parts.append(x[self.nf:][self.sensor_prior])
        return np.concatenate(parts)

    def jac(self, x: np.ndarray) -> np.ndarray:
        """d fun / dx; raises :class:`InputError` where the model cannot be evaluated."""
        self.njev += 1
        res = self.evaluate(x)
        if res.jac is None:
            raise InputError(f"the model cannot be evaluated at the estimate: "
                             f"{self._failure.reason}", file=self.setup.dataset.source)
        blocks = [res.jac[:, self.free] * self.sp[self.free]]
        if self.nq:
            blocks.append(res.jac_sensor * self.sn)
        rows = [np.hstack(blocks)]
        n = x.size
        if self.prior:
            rows.append(np.eye(self.nf, n))
        if self.nq:
            rows.append(np.eye(n)[self.nf:][self.sensor_prior])
        return np.vstack(rows)


# ----------------------------------------------------------------------------------------
# the methods


def _levenberg_marquardt(setup: FitSetup, prob: ScaledProblem, *, ftol: float,
                         warnings: list[str] | tuple[str, ...] = (),
                         x_scale: str | float = "jac") -> Estimate:
    # Imported here: scipy.optimize takes ~0.3 s to load, and importing this module must
    # stay cheap (``hipcal calibrate`` forks its figure workers after its imports).
    from scipy.optimize import least_squares

    try:
        sol = least_squares(prob.fun, prob.x0, jac=prob.jac, method="lm", xtol=setup.tol,
                            ftol=ftol, gtol=setup.tol, max_nfev=setup.max_nfev,
                            x_scale=x_scale)
    except InputError as exc:
        # Only at the start (the solver evaluates the Jacobian at accepted points): the
        # starting model cannot reach the data.
        raise InputError(f"estimation failed: {exc.reason}", file=setup.dataset.source) \
            from None
    success = sol.status > 0
    message = sol.message if success else \
        f"estimation ({setup.method}) did not converge: {sol.message}"
    if not success:
        log.info("%s", message)
    cov = np.linalg.pinv(sol.jac.T @ sol.jac) if setup.covariance else None
    return setup.result(prob, sol.x, success=success, status=sol.status, message=message,
                        nfev=sol.nfev, covariance=cov, warnings=warnings)


def fit_map(setup: FitSetup) -> Estimate:
    """All parameters with their Gaussian priors (and the sensor parameters with theirs),
    Levenberg-Marquardt to ``tol``; with ``fix_machine`` the sensor parameters only."""
    free = np.full(len(setup.names), not setup.fix_machine)
    # The variables are prior-scaled (unit prior std), so unit scaling is the natural one:
    # MINPACK's default (the Jacobian's column norms, ~1e3 here) starts with a trust region
    # of ~0.1 prior std and takes ~40 iterations on 1,000 groups instead of ~6 (issue 13).
    return _levenberg_marquardt(setup, setup.problem(free, prior=True), ftol=setup.tol,
                                x_scale=1.0)


def fit_base(setup: FitSetup) -> Estimate:
    """The base parameter set only, the others held at 0, no prior.

    Raises
    ------
    InputError
        Fewer scalar measurements than the machine has base parameters, or data that
        determine fewer of them.
    """
    ident, ds = setup.identifiability, setup.dataset
    n_base = structural_rank(setup.machine)
    if ident.n_residuals < n_base:
        raise InputError(f"base needs at least {n_base} scalar measurements, one "
                         f"per base parameter of this machine; the data have "
                         f"{ident.n_residuals}", file=ds.source, option="method")
    if ident.rank < n_base:
        raise InputError(f"base: the data determine only {ident.rank} of the "
                         f"machine's {n_base} base parameters (the others would be fixed "
                         "at 0 silently); measure more varied poses or use the map method",
                         file=ds.source, option="method")
    free = np.isin(setup.names, ident.base)
    warnings = []
    if ident.condition > BASE_CONDITION_WARNING:
        warnings.append(
            f"the base parameter set is badly conditioned on this data (condition number "
            f"{ident.condition:.2g}): measurement noise is amplified by up to that factor "
            "in the estimate; prefer --method map, or measure better-spread poses")
    prob = setup.problem(free, prior=False, start=np.where(free, setup.start, 0.0))
    # No prior: on ill-conditioned data the cost keeps creeping down along nearly-null
    # directions by fitting noise through the model's curvature while the parameters run
    # off. Stop once a step changes the cost by less than 1 % (the fit matches the data
    # to within the noise).
    return _levenberg_marquardt(setup, prob, ftol=1e-2, warnings=warnings)


def _check_paper(options: Mapping[str, object]) -> None:
    if int(options["paper_iterations"]) < 1 or not float(options["paper_lambda"]) >= 0:
        raise InputError("the paper method needs iterations >= 1 and lambda >= 0")


def fit_paper(setup: FitSetup) -> Estimate:
    """The paper's damped Gauss-Newton (Eq. 20): ``paper_iterations`` steps
    x <- x - (E^T E + lambda I)^-1 E^T r over all parameters, in prior-scaled variables
    and whitened residuals (so lambda = 1 weighs each step like one prior variance; the
    paper does not give its lambda). A step to where the model cannot be evaluated
    ends the run: ``success`` False, the estimate of the step before."""
    n_steps = int(setup.options["paper_iterations"])
    lam = float(setup.options["paper_lambda"])
    prob = setup.problem(np.ones(len(setup.names), dtype=bool), prior=False)
    x = prev = prob.x0.copy()
    e = None
    status, message, steps = 1, f"ran {n_steps} iterations", n_steps
    # One Jacobian per step, and one at the end for the covariance.
    for i in range(n_steps + 1):
        try:
            r = prob.fun(x)
            e_x = prob.jac(x)
        except InputError as exc:
            if i == 0:
                raise InputError(f"estimation failed: {exc.reason}",
                                 file=setup.dataset.source) from None
            status, steps, x = -1, i - 1, prev
            message = f"paper method diverged at iteration {i} of {n_steps}: {exc.reason}"
            log.info("%s", message)
            break
        e = e_x
        if i == n_steps:
            break
        prev = x
        x = x - np.linalg.solve(e.T @ e + lam * np.eye(x.size), e.T @ r)
    prob.njev -= 1          # the covariance (or failed) Jacobian is not an iteration
    cov = None
    if setup.covariance:
        a = np.linalg.inv(e.T @ e + lam * np.eye(x.size))
        cov = a @ (e.T @ e) @ a
    return setup.result(prob, x, success=status > 0, status=status, message=message,
                        nfev=steps, covariance=cov)


# ----------------------------------------------------------------------------------------
# the table


@dataclass(frozen=True, eq=False)
class Method:
    """An estimation method and what the pipeline needs to know about it.

    Attributes
    ----------
    name : str
        The ``--method`` value.
    fit : callable(FitSetup) -> Estimate
    summary : str
        One clause for ``--method`` help.
    prior : bool
        The estimate includes the priors: directions the data do not determine keep
        their prior mean and std (and the accuracy prediction of the linearised
        posterior describes it).
    sensor_parameters : bool
        Can estimate sensor parameters (SPEC §7.7); others need ideal sensors.
    restart_refits : bool
        Cross-validation refits start from zero (as the method's author would), not
        from the full-data estimate.
    refit_identifiability : bool
        Refits need the analysis of their own training data (e.g. its base set).
    options : mapping
        The method's own keyword options of :func:`estimate`, with defaults.
    check : callable(options) or None
        Raises :class:`InputError` for bad option values.
    """

    name: str
    fit: Callable[[FitSetup], Estimate]
    summary: str = ""
    prior: bool = False
    sensor_parameters: bool = False
    restart_refits: bool = False
    refit_identifiability: bool = False
    options: Mapping[str, object] = field(default_factory=dict)
    check: Callable[[Mapping[str, object]], None] | None = None

    def refit(self, machine: Machine, dataset: Dataset, full: Estimate,
              **kwargs: object) -> Estimate:
        """Estimate again on ``dataset`` (part of ``full``'s data), as cross-validation
        does: same sensor model, started and analysed as :attr:`restart_refits` and
        :attr:`refit_identifiability` say; ``kwargs`` go to :func:`estimate`."""
        return estimate(machine, dataset, self,
                        start=None if self.restart_refits else full.errors,
                        ident=None if self.refit_identifiability else full.identifiability,
                        sensor=full.sensor_model, **kwargs)


#: The estimation methods by name (a read-only mapping).
ESTIMATORS: Registry[Method] = Registry("estimator", "method")
#: The names ``--method`` offers (the same table).
METHODS = ESTIMATORS


def register_estimator(name: str, fit: Callable[[FitSetup], Estimate],
                       **attributes: object) -> Method:
    """Add method ``name`` to :data:`ESTIMATORS` (a new name only); ``attributes`` are
    the other fields of :class:`Method`."""
    return ESTIMATORS.add(name, Method(name, fit, **attributes))


def estimator(name: str | Method) -> Method:
    """The registered method ``name`` (a :class:`Method` is returned as is)."""
    return name if isinstance(name, Method) else ESTIMATORS.lookup(name)


register_estimator("map", fit_map, summary="all parameters with priors", prior=True,
                   sensor_parameters=True)
register_estimator("base", fit_base, summary="base set only", refit_identifiability=True)
register_estimator("paper", fit_paper, summary="the paper's damped Gauss-Newton, Eq. 20",
                   restart_refits=True, options={"paper_iterations": 7, "paper_lambda": 1.0},
                   check=_check_paper)


@many_small_calls
def estimate(machine: Machine, dataset: Dataset, method: str | Method = "map", *,
             noise_deg: float = DEFAULT_NOISE_DEG, start: ErrorParameters | None = None,
             ident: Identifiability | None = None, tol: float = 1e-10,
             covariance: bool = True, sensor: str | SensorModel = "ideal",
             fix_machine: bool = False, max_nfev: int = 200,
             prior_mean: ErrorParameters | None = None, nominal: Residuals | None = None,
             **options: object) -> Estimate:
    """Estimate the error parameters from attitude measurements (SPEC §7.4).

    Parameters
    ----------
    machine : Machine
        Nominal geometry and priors.
    dataset : Dataset
    method : str or Method
        A name in :data:`ESTIMATORS` (``map``, ``base``, ``paper``).
    noise_deg : float
        Attitude std of one measurement row, deg, where the dataset gives none.
    start : ErrorParameters, optional
        Starting point (default nominal, as the paper's eps_0 = 0).
    ident : Identifiability, optional
        A precomputed analysis of this dataset at the nominal machine.
    tol : float
        ``xtol``, ``ftol`` and ``gtol`` of ``least_squares`` (map and base).
    covariance : bool
        Compute the posterior std (one more Jacobian); False leaves ``std`` NaN.
    sensor : str or SensorModel
        Attitude sensor model (SPEC §7.7); one with parameters needs a method that
        estimates them (``map``). The sensor parameters are estimated with the
        machine and returned in ``sensor_values``; they are never part of ``errors``.
    fix_machine : bool
        Hold the machine at ``start`` and estimate the sensor parameters only (what
        the nominal machine looks like once the sensors' unknowns are accounted for).
    max_nfev : int
        Most residual evaluations of the least-squares solver.
    prior_mean : ErrorParameters, optional
        Mean of the Gaussian prior of the machine errors (default 0, the nominal
        machine): a previous (e.g. adjusted) model's errors, so a short verification
        run refines it instead of starting again; also the default ``start``.
    nominal : Residuals, optional
        :func:`hipcal.identify.attitude_residuals` of ``dataset`` at the nominal machine
        with ideal sensors and this noise, to reuse (:attr:`FitSetup.nominal`).
    options :
        The methods' own options (:attr:`Method.options`): ``paper_iterations``
        (default 7) and ``paper_lambda`` (default 1) of ``paper``. Options of other
        methods are checked and ignored.

    Returns
    -------
    Estimate
        ``success`` False (with ``message``) when the solve did not converge.

    Raises
    ------
    InputError
        Unknown method or sensor model, a bad option, a degenerate request (``base``
        with fewer residuals than base parameters, or a rank of 0), or data the
        starting model cannot reach.
    """
    m = estimator(method)
    check_noise_deg(noise_deg)
    known = {k for x in ESTIMATORS.values() for k in x.options} | set(m.options)
    unknown = sorted(set(options) - known)
    if unknown:
        raise TypeError(f"estimate() got unexpected keyword argument(s) {', '.join(unknown)}")
    # Every option is checked where it is given, whichever method runs.
    for other in dict.fromkeys([*ESTIMATORS.values(), m]):
        given = {k: options[k] for k in other.options if k in options}
        if given and other.check is not None:
            other.check({**other.options, **given})
    if dataset.n_platforms != machine.n_platforms:
        raise InputError(f"the dataset has {dataset.n_platforms} platform(s), the machine "
                         f"{machine.n_platforms}", file=dataset.source)
    noise = math.radians(noise_deg)
    model = sensor_model(sensor)
    layout = sensor_layout(model, dataset)
    if layout.size and not m.sensor_parameters:
        able = ", ".join(x.name for x in ESTIMATORS.values() if x.sensor_parameters)
        raise InputError(f"{model.name} needs the {able} method: the sensor parameters "
                         "are only determined together with the priors", option="sensor")
    ident = ident or identifiability(machine, dataset, noise=noise, sensor=model)
    if ident.rank == 0:
        raise InputError("the data determine none of the parameters (rank 0)",
                         file=dataset.source)
    names = parameter_names(machine.n_platforms)
    sp = prior_std(machine, names)
    mean = None
    if prior_mean is not None:
        if tuple(prior_mean.names) != tuple(names):
            raise InputError("the prior model has other parameters than this machine "
                             f"({len(prior_mean.names)} vs {len(names)})", option="prior_model")
        mean = np.asarray(prior_mean.values, dtype=float) / sp
    x0 = (np.zeros(len(names)) if mean is None else mean.copy()) if start is None \
        else start.values / sp
    setup = FitSetup(m.name, machine, dataset, noise, ident, layout, x0, tol, max_nfev,
                     covariance, fix_machine,
                     MappingProxyType({**m.options, **{k: options[k] for k in m.options
                                                       if k in options}}), mean,
                     nominal if not layout.size else None)
    return m.fit(setup)


def frame_uncertainty(machine: Machine, est: Estimate,
                      attitude: np.ndarray | None = None) -> np.ndarray:
    """Posterior std of each platform's attitude as the model predicts it, (P, 3) rad.

    Evaluated at the module displacements of the nominal IK of ``attitude``
    (default home): the uncertainty of the absolute platform frame that remains
    after calibration (SPEC §7.7), propagated from the posterior covariance.
    """
    if est.covariance is None:
        raise ValueError("the estimate has no covariance (estimate(..., covariance=True))")
    att = np.zeros((1, 3)) if attitude is None else np.atleast_2d(attitude)
    modules = inverse_kinematics(machine, None, att, platform=1).modules
    out = np.zeros((machine.n_platforms, 3))
    for j in range(machine.n_platforms):
        try:
            _, g = fk_jacobian(machine, est.errors, modules, platform=j + 1, check_sizes=False)
        except InputError:      # an estimate so far off that FK fails: nothing to say
            out[j] = np.nan
            continue
        out[j] = np.sqrt(np.clip(np.diag(g[0] @ est.covariance @ g[0].T), 0.0, None))
    return out
