"""Information and design criteria of a calibration plan (issue 4; SPEC §7.3, §7.4, §7.7).

Information
    For each pool pose the whitened, prior-scaled Jacobian rows of the attitude
    residuals of both platforms (:func:`hipcal.predict.design_jacobian` on the
    pool's noise-free design dataset at the nominal machine), a (3P x 123) block
    per pose. In these units the ``map`` posterior information of a design S is
    ``I + J_S^T J_S`` and its covariance ``(I + J_S^T J_S)^-1`` (linearised at the
    nominal machine). Everything is exact in the row space of the pool's Jacobian
    (rank 54 of 123 for this machine): the other directions keep their prior and
    contribute nothing to any criterion.

Criteria (``d`` is the default)
    ``d``  log det of the posterior information (maximise; well defined below full
           rank thanks to the unit prior).
    ``a``  trace of the posterior covariance of the 123 parameters (minimise).
    ``e``  smallest eigenvalue of the posterior information over the identifiable
           subspace of the pool (maximise); ties, e.g. directions no pose has
           informed yet, are broken by the next eigenvalues (leximin).
    ``o1`` Borm-Menq observability index: geometric mean of the nonzero singular
           values of the scaled Jacobian over sqrt(number of rows) (maximise).
    ``o3`` s_min / s_max over the nonzero singular values (maximise).
    ``o1`` and ``o3`` are data-only indices (no prior); their selection ranks a
    design first by its rank (numerical, 1e-7 of the largest singular value),
    then by the index. With a sensor model (SPEC §7.7) ``d``, ``a`` and ``e`` use
    the marginal posterior of the machine parameters (the sensor parameters are
    nuisance parameters, estimated with them); ``o1``, ``o3`` stay on the machine
    columns.

:class:`Engine` evaluates a criterion for many candidate designs at once by
rank-3P updates: log det(I + B Sigma B^T) by the matrix determinant lemma, the
trace by Sherman-Morrison-Woodbury.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hipcal.design import Design, check_settings, design_dataset
from hipcal.errors import InputError
from hipcal.identify import DEFAULT_NOISE_DEG
from hipcal.machine import Machine
from hipcal.names import parameter_names
from hipcal.plan.pool import Pool
from hipcal.predict import design_jacobian, logdet, sym_inv

__all__ = ["CRITERIA", "CRITERION_NAMES", "Information", "pose_information", "DesignScores",
           "design_scores"]

#: Selection criteria (lower case), in the order ``hipcal plan --help`` lists them.
CRITERIA: tuple[str, ...] = ("d", "a", "e", "o1", "o3")
CRITERION_NAMES: dict[str, str] = {
    "d": "D-optimal: log det of the posterior information (maximise)",
    "a": "A-optimal: trace of the posterior covariance (minimise)",
    "e": "E-optimal: smallest eigenvalue of the posterior information (maximise)",
    "o1": "O1 (Borm-Menq): geometric mean of the singular values / sqrt(rows) (maximise)",
    "o3": "O3: smallest / largest singular value (maximise)",
}
#: Relative rank threshold on singular values (as :func:`hipcal.identify.identifiability`).
_RTOL = 1e-7
#: Prior precision standing in for a flat prior (headings) inside the selection, in
#: units of the 1-deg scale of those parameters (std 1000 deg).
_FLAT = 1e-6
#: Candidates per batch of criterion updates.
_CHUNK = 256


@dataclass(frozen=True, eq=False)
class Information:
    """Whitened, prior-scaled attitude Jacobian rows of every pool pose (:func:`pose_information`).

    Attributes
    ----------
    blocks : ndarray, shape (N, 3P, n_params)
        Rows of pose k: d(residual / sigma)/d(eps / sigma_prior), platform-major
        (platform 1 alpha-, beta-, gamma-axis of the rotation vector, then platform 2).
    sensor_blocks : ndarray, shape (N, 3P, Q)
        Rows with respect to the sensor parameters (scaled by
        :attr:`hipcal.sensor.SensorLayout.scale`); Q = 0 for ideal sensors.
    fixed : ndarray, shape (F, n_params)
        Rows every design shares (reference rows), same units.
    fixed_sensor : ndarray, shape (F, Q)
    sensor_names : tuple of str
        The sensor parameters (one run: one heading per IMU).
    sensor_prior : ndarray of bool, shape (Q,)
        True where the sensor parameter has a finite prior (unit std in scaled units),
        False for a flat prior (headings).
    basis : ndarray, shape (n_params, r)
        Orthonormal basis of the row space of the pool's Jacobian (with the fixed rows).
    names : tuple of str
    noise_deg : float
    repeats : int
    sensor : str
    reference : str or None
    """

    blocks: np.ndarray
    sensor_blocks: np.ndarray
    fixed: np.ndarray
    fixed_sensor: np.ndarray
    sensor_names: tuple[str, ...]
    sensor_prior: np.ndarray
    basis: np.ndarray
    names: tuple[str, ...]
    noise_deg: float
    repeats: int
    sensor: str
    reference: str | None

    @property
    def rank(self) -> int:
        """Dimension of the identifiable subspace of the pool."""
        return int(self.basis.shape[1])

    def __len__(self) -> int:
        return int(self.blocks.shape[0])


def pose_information(machine: Machine, pool: Pool, *, noise_deg: float = DEFAULT_NOISE_DEG,
                     repeats: int = 1, sensor: str = "ideal", reference: str | None = None
                     ) -> Information:
    """Per-pose information of a pool: whitened, prior-scaled Jacobian blocks.

    The Jacobian is that of :func:`hipcal.identify.attitude_residuals` at the
    nominal machine on a noise-free dataset of all pool poses (module
    displacements = nominal IK, attitudes = nominal FK, both platforms measured),
    whitened by the std of a group mean (``noise_deg / sqrt(repeats)``), columns
    times :func:`hipcal.params.prior_std`.

    Parameters
    ----------
    machine : Machine
    pool : Pool
    noise_deg : float
        Attitude std of one measurement row, deg.
    repeats : int
        Rows averaged per group.
    sensor : {"ideal", "imu", "imu+tilt"}
        Attitude sensor model (SPEC §7.7); all pool poses count as one run.
    reference : {"home"}, optional
        One reference row per platform at home (std :data:`hipcal.design.REFERENCE_SIGMA_DEG`),
        shared by every design (:attr:`Information.fixed`).
    """
    noise_deg, repeats = check_settings(noise_deg, repeats, sensor, reference)
    design = Design(targets=pool.attitudes, modules=pool.modules,
                    platform_attitudes=pool.platform_attitudes, noise_deg=noise_deg,
                    repeats=repeats, sensor=sensor, reference=reference)
    jac = design_jacobian(machine, design_dataset(machine, design), design.noise, sensor)
    b, bs, snames, sprior = jac.blocks, jac.sensor_blocks, jac.sensor_names, jac.sensor_prior
    n = len(pool)
    blocks, sblocks = b[:n], bs[:n]
    n_fixed = (b.shape[0] - n) * b.shape[1]
    fixed = b[n:].reshape(n_fixed, b.shape[2])
    fixed_s = bs[n:].reshape(n_fixed, bs.shape[2])
    live = np.abs(fixed).sum(axis=1) + np.abs(fixed_s).sum(axis=1) > 0
    fixed, fixed_s = fixed[live], fixed_s[live]
    # Row space from the Gram matrix (a 123 x 123 eigenproblem: an SVD of the stacked
    # (3P N) x 123 rows costs ~20x more). Structurally null directions come out near
    # 1e-8 of the largest singular value, identifiable ones above 1e-6 for these pools.
    rows = blocks.reshape(-1, b.shape[2])
    gram = np.einsum("kra,krb->ab", blocks, blocks) + fixed.T @ fixed
    w, vec = np.linalg.eigh(gram)
    sv = np.sqrt(np.clip(w[::-1], 0.0, None))
    vec = vec[:, ::-1]
    r = int(np.sum(sv > _RTOL * sv[0])) if rows.size and sv[0] > 0 else 0
    return Information(blocks=blocks, sensor_blocks=sblocks, fixed=fixed, fixed_sensor=fixed_s,
                       sensor_names=snames, sensor_prior=sprior, basis=vec[:, :r],
                       names=parameter_names(machine.n_platforms), noise_deg=noise_deg,
                       repeats=repeats, sensor=sensor, reference=reference)


class Engine:
    """Criterion values of designs in the reduced, augmented parameter space.

    Parameters are x = [V^T eps_scaled (r); sensor_scaled (q)]; the prior
    precision is 1 except for flat sensor priors (:data:`_FLAT`).
    """

    def __init__(self, info: Information, criterion: str) -> None:
        self.criterion = criterion
        v = info.basis
        self.r = r = v.shape[1]
        self.q = info.sensor_blocks.shape[2]
        self.n_params = len(info.names)
        be = info.blocks @ v
        self.rows_e = be                                          # (N, R, r)
        self.B = np.concatenate([be, info.sensor_blocks], axis=2)  # (N, R, n)
        fe = info.fixed @ v
        self.fixed_e = fe
        f = np.concatenate([fe, info.fixed_sensor], axis=1)
        prior = np.concatenate([np.ones(r), np.where(info.sensor_prior, 1.0, _FLAT)])
        self.info0 = np.diag(prior) + f.T @ f
        self.n_rows = int((np.abs(info.blocks).sum(axis=2) > 0).sum(axis=1).max(initial=0))

    def gram(self, i: int) -> np.ndarray:
        return self.B[i].T @ self.B[i]

    def information(self, sel: Sequence[int]) -> np.ndarray:
        out = self.info0.copy()
        for i in sel:
            out += self.gram(i)
        return out

    # -- keys: a row per candidate, compared lexicographically (larger is better)

    def keys(self, base: np.ndarray, base_sel: Sequence[int], cand: np.ndarray) -> np.ndarray:
        """Criterion key of (base design + each candidate), shape (len(cand), L)."""
        c = self.criterion
        if c in ("o1", "o3"):
            return self._keys_o(base_sel, cand)
        r, q = self.r, self.q
        sig = sym_inv(base)
        sig_s = sym_inv(base[r:, r:]) if (c == "d" and q) else None
        out = []
        for k in range(0, cand.size, _CHUNK):
            b = self.B[cand[k:k + _CHUNK]]                    # (m, R, n)
            bs = b @ sig                                      # (m, R, n)
            m = np.eye(b.shape[1]) + bs @ np.swapaxes(b, 1, 2)
            if c == "d":
                g = logdet(m)
                if sig_s is not None:
                    bq = b[:, :, r:]
                    g = g - logdet(np.eye(b.shape[1]) + bq @ sig_s @ np.swapaxes(bq, 1, 2))
                out.append(g[:, None])
            elif c == "a":
                ue = bs[:, :, :r]
                x = ue @ np.swapaxes(ue, 1, 2)
                gain = np.trace(np.linalg.solve(m, x), axis1=1, axis2=2)
                out.append(gain[:, None])
            else:                                              # e: leximin of eigenvalues
                ue = bs[:, :, :r]
                new = sig[:r, :r][None] - np.swapaxes(ue, 1, 2) @ np.linalg.solve(m, ue)
                mu = np.linalg.eigvalsh(0.5 * (new + np.swapaxes(new, 1, 2)))
                out.append(1.0 / mu[:, ::-1])
        keys = np.concatenate(out) if out else np.zeros((0, 1))
        if c == "d":
            keys = keys + self._logdet(base)
        elif c == "a":
            keys = -(np.trace(sig[:r, :r]) + (self.n_params - r) - keys)
        return keys

    def _logdet(self, info: np.ndarray) -> float:
        val = float(logdet(info))
        if self.q:
            val -= float(logdet(info[self.r:, self.r:]))
        return val

    def _keys_o(self, base_sel: Sequence[int], cand: np.ndarray) -> np.ndarray:
        rows = np.vstack([self.rows_e[list(base_sel)].reshape(-1, self.r), self.fixed_e])
        out = []
        for k in range(0, cand.size, _CHUNK):
            b = self.rows_e[cand[k:k + _CHUNK]]
            stack = np.concatenate([np.broadcast_to(rows, (b.shape[0],) + rows.shape), b], axis=1)
            s = np.linalg.svd(stack, compute_uv=False)
            out.append(_o_keys(s, stack.shape[1], self.criterion))
        return np.concatenate(out) if out else np.zeros((0, 2))


def _o_keys(s: np.ndarray, m_rows: int, criterion: str) -> np.ndarray:
    """(rank, index) from singular values (M, k), descending."""
    smax = s[:, :1]
    nz = s > _RTOL * np.maximum(smax, 1e-300)
    rank = nz.sum(axis=1)
    if criterion == "o1":
        logs = np.where(nz, np.log(np.where(nz, s, 1.0)), 0.0)
        val = logs.sum(axis=1) / np.maximum(rank, 1) - 0.5 * math.log(max(m_rows, 1))
    else:
        smin = np.take_along_axis(s, np.maximum(rank - 1, 0)[:, None], axis=1)[:, 0]
        val = np.where(rank > 0, smin / np.maximum(s[:, 0], 1e-300), 0.0)
    return np.stack([rank.astype(float), np.where(rank > 0, val, -np.inf)], axis=1)


@dataclass(frozen=True)
class DesignScores:
    """Every criterion of one design (:func:`design_scores`), prior-scaled units.

    Attributes
    ----------
    log_det : float
        log det of the (marginal) posterior information of the machine parameters.
    a_trace : float
        Trace of their posterior covariance (all parameters; the unidentifiable
        ones count 1 each).
    e_min : float
        Smallest eigenvalue of the posterior information over the identifiable
        subspace of the pool.
    o1, o3 : float
        Observability indices of the data Jacobian (machine columns).
    rank : int
        Numerical rank of the data Jacobian (machine columns, 1e-7 relative).
    condition : float
        s_max / s_rank of the data Jacobian.
    n_rows : int
        Scalar measurements.
    """

    log_det: float
    a_trace: float
    e_min: float
    o1: float
    o3: float
    rank: int
    condition: float
    n_rows: int

    def value(self, criterion: str) -> float:
        """The value of ``criterion`` (``a``: the trace, to be minimised)."""
        return {"d": self.log_det, "a": self.a_trace, "e": self.e_min, "o1": self.o1,
                "o3": self.o3}[criterion]


def engine_scores(engine: Engine, sel: Sequence[int]) -> DesignScores:
    r = engine.r
    info = engine.information(sel)
    sig = sym_inv(info)
    mu = np.linalg.eigvalsh(sig[:r, :r]) if r else np.ones(1)
    rows = np.vstack([engine.rows_e[list(sel)].reshape(-1, r), engine.fixed_e])
    live = np.abs(rows).sum(axis=1) > 0
    s = np.linalg.svd(rows, compute_uv=False) if rows.size else np.zeros(1)
    rank = int(np.sum(s > _RTOL * s[0])) if s[0] > 0 else 0
    m = int(live.sum())
    o1 = float(math.exp(np.log(s[:rank]).mean()) / math.sqrt(m)) if rank else 0.0
    return DesignScores(
        log_det=engine._logdet(info),
        a_trace=float(np.trace(sig[:r, :r]) + engine.n_params - r),
        e_min=float(1.0 / mu.max()), o1=o1, o3=float(s[rank - 1] / s[0]) if rank else 0.0,
        rank=rank, condition=float(s[0] / s[rank - 1]) if rank else math.inf, n_rows=m)


def design_scores(info: Information, indices: Sequence[int]) -> DesignScores:
    """All criteria of the design made of pool poses ``indices`` (and the fixed rows)."""
    idx = np.asarray(indices, dtype=int)
    if idx.size and (idx.min() < 0 or idx.max() >= len(info)):
        raise InputError(f"pose indices must be in 0..{len(info) - 1}")
    return engine_scores(Engine(info, "d"), idx.tolist())
