"""Unit tests of the Kamali core: signals, delay buffer, filters, actuators, assumptions."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from conftest import KAMALI
from ftc_ros.core import actuators as act_mod
from ftc_ros.core.actuators import ActuatorLayer, FailureSpec
from ftc_ros.systems.kamali.assumptions import check_scenario
from ftc_ros.systems.kamali.controller import filter_realisation, nominal_matching, zoh
from ftc_ros.core.expr import ExprError, Signal
from ftc_ros.systems.kamali.plant import DelayPlant
from ftc_ros.core.signals import SignalTable
from ftc_ros.core.expr import VectorSignal
from ftc_ros.params import ParamsError
from ftc_ros.scenario import ScenarioError, load_scenario


def test_expressions_standard_forms():
    t = np.array([0.0, 1.0, 5.0, 10.0])
    assert np.allclose(Signal('4 + 0.5*sin(t)')(t), 4 + 0.5 * np.sin(t))
    assert np.allclose(Signal('0.4*sin(0.1*t) + 0.3')(t), 0.4 * np.sin(0.1 * t) + 0.3)
    assert np.array_equal(Signal('2*step(t - 5)')(t), [0.0, 0.0, 2.0, 2.0])
    assert np.allclose(Signal('cos(2*pi*0.5*t + 0.3) - exp(-t/2)')(t),
                       np.cos(np.pi * t + 0.3) - np.exp(-t / 2))
    assert Signal('1').constant and not Signal('t').constant


@pytest.mark.parametrize('bad', ['__import__("os")', 'sin t', '1 +', 'x', '3 $', ''])
def test_expressions_refuse_anything_else(bad):
    with pytest.raises(ExprError):
        Signal(bad)


def test_signal_table_same_bits_whichever_way_read():
    tab = SignalTable(VectorSignal(['0.4*sin(0.1*t) + 0.3', '4 + 0.5*sin(t)']), 500_000,
                      block=64)
    whole = tab.range(0, 300)
    for k in (0, 63, 64, 127, 200, 299):
        assert np.array_equal(tab.stages(k), whole[2 * k:2 * k + 3])
    t_half = (np.arange(601) * 500_000) / 2e9
    assert np.allclose(whole[:, 1], 4 + 0.5 * np.sin(t_half), rtol=0, atol=1e-15)


def _delay_only_plant(dt_ns, delay=1.0):
    # x' = -x(t - d): a scalar delay equation with a known solution
    A = np.zeros((1, 1))
    Ad = -np.ones((1, 1))
    return DelayPlant(A, Ad, np.zeros((1, 1)), np.zeros((1, 1)), np.ones((1, 1)), [1.0], [1.0],
                      dt_ns, delay_max=delay + 0.1)


def _analytic_delay_solution(t):
    # x' = -x(t - 1), x = 1 on [-1, 0]: method of steps on [0, 2]
    return np.where(t <= 1.0, 1.0 - t, 1.0 - t + (t - 1.0) ** 2 / 2)


def test_delay_buffer_against_analytic_solution_and_order_four():
    errs = []
    for dt_ns in (20_000_000, 10_000_000, 5_000_000):
        pl = _delay_only_plant(dt_ns)
        K = int(2.0e9 // dt_ns)
        d3 = np.ones(3)
        f3 = np.zeros((3, 1))
        for _ in range(K):
            assert pl.step([0.0], d3, f3) == 0
        errs.append(abs(pl.x[0] - _analytic_delay_solution(2.0)))
    assert errs[-1] < 1e-9
    # that solution is piecewise polynomial (RK4 + Hermite reproduce it to round-off);
    # the order is measured on a time-varying delay with a smooth forcing instead:
    # x' = -x(t - d(t)) + f(t), d(t) = 1 + 0.5 sin(t), against a fine run
    ref = _sine_delay_run(625_000)
    pl_errs = [_sine_delay_run(dt_ns) - ref for dt_ns in (20_000_000, 10_000_000, 5_000_000)]
    ratios = [abs(pl_errs[i] / pl_errs[i + 1]) for i in range(2)]
    assert all(r > 12 for r in ratios), ratios      # order 4 gives 16


def _sine_delay_run(dt_ns, T=3.0):
    A = np.zeros((1, 1))
    Ad = -np.ones((1, 1))
    pl = DelayPlant(A, Ad, np.zeros((1, 1)), np.ones((1, 1)), np.ones((1, 1)), [0.5], [0.5],
                    dt_ns, delay_max=2.0)
    dtab = SignalTable(VectorSignal(['1 + 0.5*sin(t)']), dt_ns)
    # f = x_hist + O(t^3): the history joins the solution smoothly (x', x'', x''' = 0 at 0)
    ftab = SignalTable(VectorSignal(['0.5 + sin(3*t)^3']), dt_ns)
    K = int(round(T * 1e9 / dt_ns))
    for k in range(K):
        assert pl.step([0.0], dtab.stages(k)[:, 0].copy(), ftab.stages(k)) == 0
    return pl.x[0]


def test_filters_match_scipy_signal():
    lam = [1.0, 2.0, 1.0]
    F, g = filter_realisation(lam)
    dt = 1e-3
    phi, gam = zoh(F, g, dt)
    sysd = scipy.signal.cont2discrete((F, g.reshape(-1, 1), np.eye(2), np.zeros((2, 1))), dt,
                                      method='zoh')
    assert np.allclose(phi, sysd[0], atol=1e-14)
    assert np.allclose(gam, sysd[1][:, 0], atol=1e-14)
    # the outputs are 1/Lambda and s/Lambda: compare step responses
    t = np.arange(0, 5, dt)
    z = np.zeros(2)
    out = []
    for _ in t:
        out.append(z.copy())
        z = phi @ z + gam * 1.0
    out = np.array(out)
    _, y0 = scipy.signal.step(([1.0], lam), T=t)
    _, y1 = scipy.signal.step(([1.0, 0.0], lam), T=t)
    assert np.allclose(out[:, 0], y0, atol=1e-9)
    assert np.allclose(out[:, 1], y1, atol=1e-9)


def test_actuator_law_every_mode():
    L = ActuatorLayer(['a', 'b', 'c', 'd', 'e', 'f'], [0, 0, 0, 1, 1, 1], [-2.0] * 6, [3.0] * 6,
                      1_000_000)
    L.schedule(FailureSpec(0, act_mod.STUCK, -1.0, 0.002))
    L.schedule(FailureSpec(1, act_mod.LOCK_IN_PLACE, 0.0, 0.002))
    L.schedule(FailureSpec(2, act_mod.FLOAT, 0.0, 0.002))
    L.schedule(FailureSpec(3, act_mod.HARD_OVER, -1.0, 0.002))
    L.schedule(FailureSpec(4, act_mod.LOSS_OF_EFFECTIVENESS, 0.25, 0.002, duration=0.002))
    v = np.array([1.0, 1.5, 1.0, 1.0, 2.0, 10.0])
    u0 = L.step(v).copy()
    assert np.array_equal(u0, [1.0, 1.5, 1.0, 1.0, 2.0, 3.0])      # healthy, clipped at 3
    L.step(v * 0.5)
    u2 = L.step(v).copy()                                           # failures take effect at k=2
    assert np.array_equal(u2, [-1.0, 0.75, 0.0, -2.0, 0.5, 3.0])
    L.step(v)
    u4 = L.step(v).copy()                                           # LoE lasted 2 ms: repaired
    assert u4[4] == 2.0 and u4[1] == 0.75
    assert L.mode.tolist() == [1, 2, 3, 4, 0, 0]


def test_assumption_checks_paper_values_pass():
    rep = check_scenario(load_scenario(KAMALI))
    assert rep.ok, rep.text()
    assert len(rep.patterns) == 3


def test_a33_plus_two_fails_a2():
    scn = load_scenario(KAMALI, ['plant.a=[-1.0, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 2.0]'])
    rep = check_scenario(scn)
    assert not rep.ok
    nominal = rep.patterns[0]
    assert nominal.label == 'no failure' and any('A2' in p for p in nominal.problems)
    # the one finite zero moves from -1.72 to +1.83 (independent check: eig((I - B (CB)^-1 C) A))
    assert np.isclose(nominal.zeros.real.max(), 11 / 6)


def test_flipped_sign_d2_fails_a6():
    rep = check_scenario(load_scenario(KAMALI, ['controller.sign_d=[1, 1]']))
    assert not rep.ok
    assert 'A6' in rep.text() and 'controller.sign_d' in rep.text()


def test_nu0_below_observability_index_fails_a3():
    # C of rank one: observability index 3 > nu0 = 2 (Lambda of degree 1)
    scn = load_scenario(KAMALI, ['controller.lambda=[1.0, 1.0]',
                                 'plant.c=[1.0, 1.0, 0.5, 2.0, 2.0, 1.0]'])
    rep = check_scenario(scn)
    assert not rep.ok and 'A3: nu0 = 2' in rep.text() and 'observability index 3' in rep.text()


def test_nominal_matching_is_exact_for_paper_plant():
    scn = load_scenario(KAMALI)
    from ftc_ros.systems.kamali.engine import nominal_input_matrix
    Ke, K1, K2, Kr, resid = nominal_matching(scn.A, nominal_input_matrix(scn), scn.C, scn.lam,
                                             scn.a_m)
    assert resid < 1e-8


@pytest.mark.parametrize('override, key', [
    ('plant.a=[1.0, 2.0]', 'plant.a'),
    ('plant.delay=4 + foo(t)', 'plant.delay'),
    ('controller.lambda=[1.0, -2.0, 1.0]', 'controller.lambda'),
    ('actuators.groups=[0, 0, 0, 0]', 'actuators.groups'),
    ('failures.modes=[stuck, melted]', 'failures.modes'),
])
def test_bad_configuration_names_the_key(override, key):
    with pytest.raises((ParamsError, ScenarioError)) as exc:
        load_scenario(KAMALI, [override])
    assert key in str(exc.value)


def test_malformed_yaml_file_names_file_and_key(tmp_path):
    text = KAMALI.read_text().replace('a_m: [1.0, 1.0]', 'a_m: [1.0, 1]')
    bad = tmp_path / 'bad.yaml'
    bad.write_text(text)
    with pytest.raises(ParamsError) as exc:
        load_scenario(bad)
    assert 'bad.yaml' in str(exc.value) and 'reference.a_m' in str(exc.value)
