"""Selection of the poses of a calibration plan (issue 4; SPEC §7.4).

Greedy forward selection of K pool poses (K given), each step adding the pose
with the best criterion value (:mod:`hipcal.plan.criteria`), then Fedorov
exchange passes: each chosen pose in turn is replaced by the best pool pose when
that strictly improves the criterion, until a whole pass changes nothing.
Exchange finds a local optimum, so for ``d`` and ``a`` (cheap) it is also run
from 4 seeded random designs and the best result kept. Ties are broken by a
seeded random priority, so a plan is deterministic for a given seed.

:func:`plan_poses` runs it all (pool, information, selection) and returns a
:class:`Plan`: the chosen :class:`hipcal.design.Design` and how it was chosen.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hipcal.design import Design, check_settings, home_pose
from hipcal.errors import InputError
from hipcal.identify import DEFAULT_NOISE_DEG
from hipcal.machine import Machine
from hipcal.motion import poses_from_spec
from hipcal.names import parameter_names
from hipcal.plan.criteria import (
    CRITERIA,
    DesignScores,
    Engine,
    Information,
    engine_scores,
    pose_information,
)
from hipcal.plan.pool import DEFAULT_POOL, PAPER_LAW, Pool, candidate_pool

__all__ = ["Progress", "Selection", "select_poses", "Plan", "plan_poses",
           "PLAN_MEMORY_BYTES", "check_pool_size"]

#: Memory bound of a plan, bytes (2 GiB, issue 13): a pool whose information would not
#: fit is refused before any work (:func:`check_pool_size`).
PLAN_MEMORY_BYTES = 2 * 2**30
#: Jacobian-block-sized arrays per pool pose alive at once (the pose blocks and rows of
#: :func:`hipcal.plan.criteria.pose_information`, the engine's reduced rows, temporaries).
_PLAN_COPIES = 5

#: Relative tolerance below which two criterion values count as equal.
_TIE = 1e-9
#: Random exchange starts besides the greedy one, for the cheap criteria d and a.
_RESTARTS = 4

Progress = Callable[[str, int, int], None]


def say(progress: Progress | None, stage: str, done: int, total: int) -> None:
    if progress is not None:
        progress(stage, done, total)


def _best(keys: np.ndarray, priority: np.ndarray) -> int:
    """Row of the lexicographically largest key; ties (within :data:`_TIE`) by priority."""
    cand = np.argsort(priority, kind="stable")
    for col in range(keys.shape[1]):
        v = keys[cand, col]
        top = v.max()
        if not np.isfinite(top):
            continue
        cand = cand[v >= top - _TIE * max(1.0, abs(top))]
        if cand.size == 1:
            break
    return int(cand[0])


def _better(a: np.ndarray, b: np.ndarray) -> bool:
    """a strictly better than b, lexicographically with tolerance :data:`_TIE`."""
    for x, y in zip(a, b, strict=True):
        tol = _TIE * max(1.0, abs(y) if np.isfinite(y) else 1.0)
        if x > y + tol:
            return True
        if x < y - tol:
            return False
    return False


@dataclass(frozen=True)
class Selection:
    """Result of :func:`select_poses`, in the manner of ``scipy.optimize.OptimizeResult``.

    Attributes
    ----------
    indices : ndarray of int, shape (K,)
        Chosen pool poses, in selection order (exchanges replace in place).
    criterion : str
    value : float
        The criterion value of the final design (``DesignScores.value``).
    greedy_value : float
        After the greedy stage.
    starts : int
        Exchange starts (the greedy design and random ones); the best is kept.
    scores : DesignScores
    swaps : int
        Exchanges made, over all starts.
    passes : int
        Exchange passes run, over all starts.
    converged : bool
        For the kept design, a whole pass found no improving swap.
    seed : int
    time_s : float
    """

    indices: np.ndarray
    criterion: str
    value: float
    greedy_value: float
    scores: DesignScores
    swaps: int
    passes: int
    converged: bool
    seed: int
    time_s: float
    starts: int = 1


def select_poses(info: Information, groups: int, criterion: str = "d", *, seed: int = 0,
                 max_passes: int = 100, restarts: int | None = None,
                 progress: Progress | None = None) -> Selection:
    """Choose ``groups`` pool poses maximising an information criterion.

    Greedy forward selection, then Fedorov exchange passes until no swap of a
    chosen pose for a pool pose improves the criterion (or ``max_passes``); the
    exchange is also run from ``restarts`` seeded random designs and the best
    result is kept (exchange finds local optima). See the module docstring for
    the criteria.

    Parameters
    ----------
    info : Information
    groups : int
        K, 1 <= K <= len(info); every pool pose is used at most once.
    criterion : {"d", "a", "e", "o1", "o3"}
    seed : int
        Seed of the tie-breaking priority.
    max_passes : int
        Exchange passes at most, per start.
    restarts : int, optional
        Random starts besides the greedy one; default 4 for ``d`` and ``a`` (cheap),
        0 for ``e``, ``o1``, ``o3`` (a start costs seconds on 2000 poses).
    progress : callable(stage, done, total), optional

    Raises
    ------
    InputError
        Bad K or criterion.
    """
    t0 = time.perf_counter()
    crit = str(criterion).strip().lower()
    if crit not in CRITERIA:
        raise InputError(f"must be one of {', '.join(CRITERIA)}, got {criterion!r}",
                         option="criterion")
    n = len(info)
    if isinstance(groups, bool) or int(groups) != groups or groups < 1:
        raise InputError(f"must be a positive integer, got {groups}", option="groups")
    groups = int(groups)
    if groups > n:
        raise InputError(f"{groups} exceeds the {n} feasible poses of the pool", option="groups")
    if restarts is None:
        restarts = _RESTARTS if crit in ("d", "a") else 0
    if isinstance(restarts, bool) or int(restarts) != restarts or restarts < 0:
        raise InputError(f"restarts must be an integer >= 0, got {restarts}")
    eng = Engine(info, crit)
    rng = np.random.default_rng(seed)
    priority = rng.permutation(n)
    sel: list[int] = []
    base = eng.info0.copy()
    for step in range(groups):
        avail = np.setdiff1d(np.arange(n), sel)
        keys = eng.keys(base, sel, avail)
        c = int(avail[_best(keys, priority[avail])])
        sel.append(c)
        base = base + eng.gram(c)
        say(progress, "greedy selection", step + 1, groups)
    greedy = engine_scores(eng, sel).value(crit)
    starts = [sel] + [rng.choice(n, groups, replace=False).tolist()
                      for _ in range(int(restarts) if groups < n else 0)]
    best: tuple[list[int], DesignScores, bool] | None = None
    swaps = passes = 0
    for k, start in enumerate(starts):
        stage = "exchange passes" if k == 0 else f"exchange passes (restart {k})"
        found, nswap, npass, conv = _exchange(eng, list(start), priority, max_passes,
                                              progress, stage)
        swaps, passes = swaps + nswap, passes + npass
        sc = engine_scores(eng, found)
        if best is None or _better(_design_key(sc, crit), _design_key(best[1], crit)):
            best = (found, sc, conv)
    assert best is not None
    sel, scores, converged = best
    return Selection(indices=np.array(sel, dtype=int), criterion=crit, value=scores.value(crit),
                     greedy_value=greedy, scores=scores, swaps=swaps, passes=passes,
                     converged=converged, seed=int(seed), time_s=time.perf_counter() - t0,
                     starts=len(starts))


def _design_key(sc: DesignScores, crit: str) -> np.ndarray:
    """Comparable key of a whole design (larger is better)."""
    return np.array({"d": (sc.log_det,), "a": (-sc.a_trace,), "e": (sc.e_min,),
                     "o1": (sc.rank, sc.o1), "o3": (sc.rank, sc.o3)}[crit], dtype=float)


def _exchange(eng: Engine, sel: list[int], priority: np.ndarray, max_passes: int,
              progress: Progress | None, stage: str) -> tuple[list[int], int, int, bool]:
    """Fedorov exchange passes from ``sel``: (design, swaps, passes, converged)."""
    n = priority.size
    swaps = passes = 0
    while passes < max_passes:
        passes += 1
        changed = 0
        info_sel = eng.information(sel)        # from scratch each pass: no update drift
        for p in range(len(sel)):
            i = sel[p]
            rest = sel[:p] + sel[p + 1:]
            base = info_sel - eng.gram(i)
            avail = np.setdiff1d(np.arange(n), rest)
            keys = eng.keys(base, rest, avail)
            k = _best(keys, priority[avail])
            c = int(avail[k])
            if c != i and _better(keys[k], keys[int(np.searchsorted(avail, i))]):
                sel[p] = c
                info_sel = base + eng.gram(c)
                changed += 1
        swaps += changed
        say(progress, stage, passes, max_passes if changed else passes)
        if not changed:
            return sel, swaps, passes, True
    return sel, swaps, passes, False


@dataclass(frozen=True, eq=False)
class Plan:
    """A calibration plan (:func:`plan_poses`): the poses to measure and how they were chosen.

    Attributes
    ----------
    design : Design
        The poses to command and how they are measured: target attitudes of platform
        1 (rad), the nominal module displacements to command (mm), where each
        platform goes (nominal machine, rad), noise, repeats, sensor model and
        reference rows (``"home"``: the plan ends with one reference row per
        platform at home; a fixture pins one platform at a time, SPEC §7.7).
    selection : Selection
    pool : Pool
    time_s : float
        Wall time of the whole plan (pool, Jacobians, selection).
    """

    design: Design
    selection: Selection
    pool: Pool
    time_s: float

    @property
    def attitudes(self) -> np.ndarray:
        """Target attitudes of platform 1, shape (K, 3), rad."""
        return self.design.targets

    @property
    def modules(self) -> np.ndarray:
        """Nominal module displacements to command, shape (K, 3), mm."""
        return self.design.modules

    @property
    def platform_attitudes(self) -> np.ndarray:
        """Where each platform goes (nominal machine), shape (K, P, 3), rad."""
        return self.design.platform_attitudes

    @property
    def noise_deg(self) -> float:
        return self.design.noise_deg

    @property
    def repeats(self) -> int:
        return self.design.repeats

    @property
    def sensor(self) -> str:
        return self.design.sensor

    @property
    def reference(self) -> str | None:
        return self.design.reference

    @property
    def groups(self) -> int:
        return int(self.attitudes.shape[0])

    @property
    def criterion(self) -> str:
        return self.selection.criterion

    def table(self, machine: Machine) -> tuple[list[str], list[list[object]]]:
        """CSV header and columns: ``group,alpha_deg,beta_deg,gamma_deg,L1_mm,L2_mm,L3_mm``.

        With reference rows, two more columns: ``reference`` (1 on the rows where a
        fixture pins platform ``reference_platform`` at home) and
        ``reference_platform``.
        """
        deg = np.rad2deg(self.attitudes)
        mod = self.modules
        k = self.groups
        header = ["group", "alpha_deg", "beta_deg", "gamma_deg", "L1_mm", "L2_mm", "L3_mm"]
        group = list(range(1, k + 1))
        ref: list[object] = [0] * k
        refp: list[object] = [""] * k
        if self.reference == "home":
            home = home_pose(machine)[0]
            for j in range(machine.n_platforms):
                deg = np.vstack([deg, np.zeros((1, 3))])
                mod = np.vstack([mod, home])
                group.append(k + j + 1)
                ref.append(1)
                refp.append(j + 1)
        cols: list[list[object]] = [group] + [list(map(float, deg[:, a])) for a in range(3)] + \
            [list(map(float, mod[:, a])) for a in range(3)]
        if self.reference == "home":
            header += ["reference", "reference_platform"]
            cols += [ref, refp]
        return header, cols


def plan_poses(machine: Machine, groups: int, *, pool: str | Pool = DEFAULT_POOL,
               criterion: str = "d", seed: int = 0, noise_deg: float = DEFAULT_NOISE_DEG,
               repeats: int = 1, sensor: str = "ideal", reference: str | None = None,
               law: str = PAPER_LAW, stroke: tuple[float, float] | None = None,
               min_inv_condition: float | None = None, max_passes: int = 100,
               progress: Progress | None = None) -> Plan:
    """Plan ``groups`` calibration poses: feasible pool, information, selection.

    Parameters
    ----------
    machine : Machine
    groups : int
        K, the number of pose groups to measure.
    pool : str or Pool
        Pose set of the candidates (:func:`candidate_pool`), or a pool.
    criterion : {"d", "a", "e", "o1", "o3"}
    seed : int
        Seed of ``random:N`` pools and of the tie-breaking.
    noise_deg, repeats :
        Attitude std of one row (deg) and rows per group.
    sensor : {"ideal", "imu", "imu+tilt"}
        Sensor model of the calibration (SPEC §7.7): its nuisance parameters are
        accounted for in ``d``, ``a`` and ``e``.
    reference : {"home"}, optional
        Add one reference row per platform at home to the plan.
    law, stroke, min_inv_condition :
        Passed to :func:`candidate_pool`.
    max_passes : int
        Exchange passes at most.
    progress : callable(stage, done, total), optional

    Raises
    ------
    InputError
        Bad K (< 1 or more than the feasible poses), pool, criterion or option.
    """
    t0 = time.perf_counter()
    crit = str(criterion).strip().lower()
    if crit not in CRITERIA:
        raise InputError(f"must be one of {', '.join(CRITERIA)}, got {criterion!r}",
                         option="criterion")
    if isinstance(groups, bool) or int(groups) != groups or groups < 1:
        raise InputError(f"must be a positive integer, got {groups}", option="groups")
    check_settings(noise_deg, repeats, sensor, reference)
    if not isinstance(pool, Pool):
        check_pool_size(machine, len(poses_from_spec(pool, law=law, seed=seed)), str(pool))
        say(progress, "candidate pool", 0, 1)
        pool = candidate_pool(machine, pool, seed=seed, law=law, stroke=stroke,
                              min_inv_condition=min_inv_condition)
        say(progress, "candidate pool", 1, 1)
    if groups > len(pool):
        raise InputError(f"{groups} exceeds the {len(pool)} feasible poses of pool "
                         f"{pool.spec}", option="groups")
    check_pool_size(machine, len(pool), pool.spec)
    say(progress, "information", 0, 1)
    info = pose_information(machine, pool, noise_deg=noise_deg, repeats=repeats, sensor=sensor,
                            reference=reference)
    say(progress, "information", 1, 1)
    sel = select_poses(info, groups, crit, seed=seed, max_passes=max_passes, progress=progress)
    idx = sel.indices
    design = Design(targets=pool.attitudes[idx], modules=pool.modules[idx],
                    platform_attitudes=pool.platform_attitudes[idx], noise_deg=float(noise_deg),
                    repeats=int(repeats), sensor=sensor, reference=reference)
    return Plan(design=design, selection=sel, pool=pool, time_s=time.perf_counter() - t0)


def check_pool_size(machine: Machine, n_poses: int, spec: str,
                    limit: int | None = None) -> int:
    """Refuse a pool of ``n_poses`` candidates whose information would exceed ``limit``
    bytes (default :data:`PLAN_MEMORY_BYTES`); returns the estimate, bytes.

    Raises
    ------
    InputError
        Naming the limit and the largest pool that fits (``option="pool"``).
    """
    limit = PLAN_MEMORY_BYTES if limit is None else int(limit)
    per_pose = 3 * machine.n_platforms * len(parameter_names(machine.n_platforms)) * 8 \
        * _PLAN_COPIES
    need = int(n_poses) * per_pose
    if need > limit:
        raise InputError(f"{spec}: {n_poses} candidate poses need about "
                         f"{need / 2**30:.1f} GiB for their information, more than the plan "
                         f"limit of {limit / 2**30:.0f} GiB; use at most {limit // per_pose} "
                         "candidates (e.g. random:50000)", option="pool")
    return need
