"""Kamali 2017, Section 6, reproduced offline: tracking after each failure, baselines, variants."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from conftest import KAMALI
from ftc_ros.systems.kamali.engine import run_offline
from ftc_ros.core.result import STATUS_DIVERGED, STATUS_OK
from ftc_ros.report import compute_metrics
from ftc_ros.scenario import load_scenario


@pytest.fixture(scope='module')
def paper_run():
    scn = load_scenario(KAMALI)
    return scn, run_offline(scn)


def test_paper_values_track_after_each_failure(paper_run):
    scn, res = paper_run
    assert res.status == STATUS_OK and res.steps == 400_000
    assert np.all(np.isfinite(res.x)) and np.abs(res.x).max() < 10
    m = compute_metrics(res, {'recovery': 1e-2})
    assert [f['actuator'] for f in m['failures']] == ['u12', 'u21']
    assert [f['time'] for f in m['failures']] == [60.0, 100.0]
    for f in m['failures']:
        # |e| back below 1e-2 (and staying there) within 3 s of each failure
        assert f['recovered'] and f['recovery_time'] < 3.0, f
    en = res.e_norm
    assert en[res.t >= 60.0].max() < 0.5
    assert en[res.t >= 150.0].max() < 1e-3
    # the stuck actuators apply their stuck values, the others follow the command
    assert np.all(res.u[res.t >= 60.0, 1] == -1.0)
    assert np.all(res.u[res.t >= 100.0, 2] == 0.5)
    assert np.array_equal(res.u[:, 0], res.v[:, 0])
    # equal control within a group (eq. (8))
    assert np.array_equal(res.v[:, 0], res.v[:, 1]) and np.array_equal(res.v[:, 2], res.v[:, 3])


def test_frozen_adaptation_fails_after_the_failures_and_report_says_so():
    scn = load_scenario(KAMALI)
    res = run_offline(scn, kind='frozen')
    assert res.status == STATUS_DIVERGED
    assert res.t[-1] > 60.0                      # it is the failures that break it
    m = compute_metrics(res, label='frozen adaptation')
    assert not m['verdict']['bounded']
    assert 'DIVERGED' in m['verdict']['summary']


def test_fixed_model_matching_fails():
    res = run_offline(load_scenario(KAMALI), kind='fixed')
    assert res.status == STATUS_DIVERGED


SIGNS = list(itertools.product(range(3), range(3)))


@pytest.mark.parametrize('col1, col2', SIGNS)
def test_every_placement_of_the_a_d_minus_signs_stays_bounded(col1, col2):
    # rows 1 and 2 of A_d each carry one minus sign, column unknown (docs/kamali2017.md)
    ad = np.array([[0.1, 0.4, 0.4], [0.1, 0.7, 0.3], [0.2, 0.3, 0.1]])
    ad[0, col1] *= -1
    ad[1, col2] *= -1
    scn = load_scenario(KAMALI, ['plant.a_d=' + str(ad.ravel().tolist())])
    res = run_offline(scn)
    assert res.status == STATUS_OK, res.message
    assert np.abs(res.x).max() < 50 and np.abs(res.v).max() < 100
    assert res.e_norm[res.t >= 150.0].max() < 1e-2


def test_trajectories_converge_as_dt_halves():
    # closed loop: controller sampled with zero-order hold, estimates by forward Euler,
    # so the sampled-data loop is first order in dt (ratio 2 per halving); the plant's
    # own integrator is of order 4 (test_core_units). Compared over [0, 70] s: the
    # start-up transient and the first failure.
    ys = {}
    for dt in (1e-3, 5e-4, 2.5e-4, 1.25e-4):
        scn = load_scenario(KAMALI, [f'scenario.dt={dt}'])
        res = run_offline(scn, duration=70.0)
        step = int(round(1e-3 / dt))
        ys[dt] = res.y[::step]
    d = [np.abs(ys[a] - ys[b]).max() for a, b in ((1e-3, 5e-4), (5e-4, 2.5e-4),
                                                   (2.5e-4, 1.25e-4))]
    assert d[0] > d[1] > d[2], d
    assert d[1] / d[2] > 1.6, d
