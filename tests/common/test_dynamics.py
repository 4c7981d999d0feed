import casadi as ca
import numpy as np
import pytest

from common import dynamics
from common.dynamics import PlateModel


@pytest.fixture(scope="module")
def model():
    return PlateModel()


def _random_states(n, seed=0):
    rng = np.random.default_rng(seed)
    s = np.column_stack([
        rng.uniform(-0.13, 0.13, n), rng.uniform(-0.11, 0.11, n),
        rng.normal(0, 0.2, n), rng.normal(0, 0.2, n),
        rng.uniform(-0.15, 0.15, n), rng.uniform(-0.1, 0.1, n),
    ])
    return s, rng.uniform(-1.5, 1.5, (n, 2))


def test_numpy_and_casadi_models_are_equal(model):
    f = dynamics.casadi_dynamics(model)
    states, inputs = _random_states(200)
    ours = dynamics.derivative(states, inputs, model)
    theirs = np.array([np.asarray(f(s, u)).ravel() for s, u in zip(states, inputs)])
    np.testing.assert_allclose(ours, theirs, rtol=1e-12, atol=1e-14)


def test_mx_build_equals_sx_build(model):
    states, inputs = _random_states(5, seed=1)
    sx, mx = dynamics.casadi_step(model, 0.01, "SX"), dynamics.casadi_step(model, 0.01, "MX")
    for s, u in zip(states, inputs):
        np.testing.assert_allclose(np.asarray(sx(s, u)), np.asarray(mx(s, u)), rtol=1e-12)


def test_rk4_step_matches_in_numpy_and_casadi(model):
    F = dynamics.casadi_step(model, 1 / 55)
    states, inputs = _random_states(20, seed=2)
    for s, u in zip(states, inputs):
        ours = dynamics.rk4(lambda a, b: dynamics.derivative(a, b, model), s, u, 1 / 55)
        np.testing.assert_allclose(ours, np.asarray(F(s, u)).ravel(), rtol=1e-12, atol=1e-14)


def test_ball_accelerates_downhill_with_documented_sign(model):
    s = np.zeros(6)
    s[4] = np.radians(5)  # positive alpha
    s[5] = -np.radians(3)  # negative beta
    d = dynamics.derivative(s, np.zeros(2), model)
    assert d[2] == pytest.approx(model.gain * np.sin(np.radians(5)))
    assert d[3] == pytest.approx(-model.gain * np.sin(np.radians(3)))


@pytest.mark.parametrize("speed", [0.0, 0.05])
def test_linearisation_is_the_casadi_jacobian(model, speed):
    s = ca.SX.sym("s", 6)
    u = ca.SX.sym("u", 2)
    f = dynamics.casadi_dynamics(model)
    jac = ca.Function("j", [s, u], [ca.jacobian(f(s, u), s), ca.jacobian(f(s, u), u)])
    a, b = dynamics.linearized(model, speed)
    # Row for vx at (vx = speed, vy = 0); row for vy at (vx = 0, vy = speed).
    ja_x, jb = (np.asarray(m) for m in jac([0, 0, speed, 0, 0, 0], [0, 0]))
    ja_y, _ = (np.asarray(m) for m in jac([0, 0, 0, speed, 0, 0], [0, 0]))
    np.testing.assert_allclose(a[2], ja_x[2], atol=1e-12)
    np.testing.assert_allclose(a[3], ja_y[3], atol=1e-12)
    np.testing.assert_allclose(b, jb, atol=1e-12)


def test_exact_discretisation_matches_fine_integration(model):
    a, b = dynamics.linearized(model, 0.05)
    ad, bd = dynamics.discretize(a, b, 1 / 55)
    x = np.array([0.01, -0.02, 0.05, 0.0, 0.02, -0.01])
    u = np.array([0.3, -0.2])
    fine = x.copy()
    n = 20000
    for _ in range(n):
        fine = fine + (a @ fine + b @ u) * (1 / 55 / n)
    np.testing.assert_allclose(ad @ x + bd @ u, fine, atol=1e-7)
