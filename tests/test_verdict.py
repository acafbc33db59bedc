"""verdict: each criterion's test holds its false-alarm rate and finds what it is for."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hipcal.verdict import (
    SIGNIFICANCE,
    Reason,
    decide,
    design_reason,
    fit_reason,
    frame_reason,
    heldout_reason,
    latency_fit,
    prior_reason,
    structure_reasons,
)


def test_fit_reason_passes_noise_and_flags_excess() -> None:
    rng = np.random.default_rng(1)
    n, rank = 600, 54
    alarms = sum(fit_reason(float(np.sum(rng.standard_normal(n - rank) ** 2)), n, rank, 0.003)
                 is not None for _ in range(2000))
    assert alarms <= 2000 * SIGNIFICANCE * 5
    r = fit_reason(9.0 * (n - rank), n, rank, 0.003)     # residual 3x the noise
    assert r is not None and r.level == "check" and r.code == "fit"
    assert "3 times" in r.text
    r = fit_reason(144.0 * (n - rank), n, rank, 0.003)   # 12x: do not use
    assert r is not None and r.level == "do-not-use"
    assert fit_reason(1.0, 50, 54, 0.003).level == "check"  # no degrees of freedom left


def test_heldout_reason_uses_the_chi_square_of_the_ratio() -> None:
    rng = np.random.default_rng(2)
    pred = np.full((2, 3), 0.004)
    n = np.array([20, 20])
    alarms = 0
    for _ in range(2000):
        achieved = np.sqrt(np.mean((0.004 * rng.standard_normal((20, 2, 3))) ** 2, axis=0))
        alarms += heldout_reason(achieved, pred, n) is not None
    assert alarms <= 2000 * SIGNIFICANCE * 5
    achieved = pred.copy()
    achieved[1, 2] = 0.012                               # 3x on one axis, 20 groups
    r = heldout_reason(achieved, pred, n)
    assert r is not None and r.level == "check" and "platform 2 gamma" in r.text
    achieved[1, 2] = 0.11                                # 28x: the paper's data
    assert heldout_reason(achieved, pred, n).level == "do-not-use"
    assert heldout_reason(np.full((1, 3), np.nan), np.full((1, 3), 0.01), np.array([0])) is None


def test_prior_reason_expects_one_in_123_by_chance() -> None:
    names = [f"p{k}" for k in range(123)]
    std = np.full(123, 0.5)
    v = np.zeros(123)
    v[5] = 1.6                                            # 3.2 sigma: chance
    assert prior_reason(names, v, std) is None
    v[7] = -10.0                                          # 20 sigma
    r = prior_reason(names, v, std)
    assert r is not None and r.code == "prior" and "p7 20.0 sigma" in r.text
    assert "--priors fit" in r.action


def test_latency_fit_recovers_a_delay() -> None:
    rng = np.random.default_rng(3)
    rate = rng.normal(0, 1.0, (200, 3))                   # rad/s
    tau = 0.005
    res = -tau * rate + 1e-5 * rng.standard_normal((200, 3))
    est, std = latency_fit(res, rate)
    assert abs(est - tau) < 4 * std and std < 1e-6


def test_structure_reasons_name_latency_drift_and_heading() -> None:
    rng = np.random.default_rng(4)
    m = 60
    noise = 0.003 * rng.standard_normal((m, 3))
    rate = rng.normal(0, 60.0, (m, 3))                    # deg/s
    assert structure_reasons(noise, rate_deg_s=rate) == []
    found = structure_reasons(noise - 0.004 * rate, rate_deg_s=rate)
    assert [r.code for r in found] == ["latency"]
    assert "4 ms" in found[0].text or "4.0 ms" in found[0].text
    t = np.tile(np.arange(30.0), 2)
    run = np.repeat([1, 2], 30)
    drift = noise.copy()
    drift[:, 2] += 0.002 * t
    assert "drift" in [r.code for r in structure_reasons(drift, t_s=t, run=run)]
    head = noise.copy()
    head[run == 2, 2] += 0.05
    assert "heading" in [r.code for r in structure_reasons(head, t_s=t, run=run)]
    assert structure_reasons(noise, t_s=t, run=run) == []


def test_design_and_frame_reasons() -> None:
    assert design_reason(np.array([0.002, 0.004, 0.003]), 0.01, "workspace") is None
    r = design_reason(np.array([0.002, 0.04, 0.003]), 0.01, "workspace random:500")
    assert r is not None and "beta" in r.text and "hipcal plan" in r.action
    f = np.array([[0.16, 0.18, 0.2], [0.001, 0.001, 0.002]])
    r = frame_reason(f, np.array([False, True]), 0.01)
    assert r is not None and "platform 1" in r.text and "reference" in r.action
    assert frame_reason(f, np.array([True, True]), 0.01) is None


def test_decide_ranks_by_severity() -> None:
    a = Reason("check", "prior", "a")
    b = Reason("do-not-use", "fit", "b")
    c = Reason("info", "two-station", "c")
    v = decide([a, None, c, b])
    assert v.level == "do-not-use"
    assert [r.code for r in v.reasons] == ["fit", "prior", "two-station"]
    assert v.headline().startswith("verdict: do-not-use: b")
    assert decide([c]).level == "ok"
    assert decide([]).headline() == "verdict: ok: no criterion found a problem"
    d = v.to_dict()
    assert d["verdict"] == "do-not-use" and d["reasons"] == ["b", "a"]
    assert all(x["value"] is None or math.isfinite(x["value"]) for x in d["findings"])


@pytest.mark.parametrize("level", ["info", "check", "do-not-use"])
def test_reason_to_dict_is_strict_json(level: str) -> None:
    import json

    def strict(c: str) -> None:
        raise ValueError(c)

    text = json.dumps(Reason(level, "x", "t", "a", math.nan).to_dict(), allow_nan=False)
    assert json.loads(text, parse_constant=strict)["value"] is None


def test_latency_score_finds_what_the_parameters_cannot_mimic():
    from hipcal.verdict import latency_reason, latency_score

    rng = np.random.default_rng(0)
    m, n = 200, 5
    a = rng.standard_normal((m, n))
    c = 1000.0 * rng.standard_normal(m)      # whitened residuals per s of delay
    tau = 0.004
    r = -tau * c + rng.standard_normal(m)     # whitened: unit noise
    # the residual of a least-squares fit is orthogonal to the design
    r = r - a @ np.linalg.lstsq(a, r, rcond=None)[0]
    est, std, p = latency_score(r, c, a, m - n)
    assert est == pytest.approx(tau, rel=0.05) and p < 1e-6
    reason = latency_reason(est, std, p)
    assert reason is not None and reason.code == "latency" and reason.value == pytest.approx(4, 0.1)
    # a direction the parameters mimic exactly explains nothing
    _, _, p = latency_score(r, a[:, 0], a, m - n)
    assert p == 1.0
    # pure noise: nothing found
    r0 = rng.standard_normal(m)
    assert latency_reason(*latency_score(r0 - a @ np.linalg.lstsq(a, r0, rcond=None)[0],
                                         c, a, m - n)) is None
