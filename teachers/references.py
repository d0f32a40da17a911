"""Reference controllers used as simulated teachers.

Each reference is a plain, deterministic and stateless function ``obs -> action``: it takes the
environment's observation (any float array) and returns a ``float64`` array of the action's shape, clipped
to the action space's bounds. They stand in for a competent human when the teacher is simulated
(the corrective feedback is the sign of ``reference(obs) - policy(obs)``) and serve as a performance
ceiling in benchmarks.

* :func:`pendulum_swingup`: gymnasium ``Pendulum-v1``, energy pumping plus LQR at the top.
* :func:`cartpole_lqr`: the continuous Cart-Pole of :mod:`gpc.cartpole`, discrete-time LQR.
* :func:`lunarlander_heuristic`: gymnasium ``LunarLander-v3`` (``continuous=True``), gymnasium's own
  heuristic pilot.

The returns quoted in the docstrings were measured over seeds 0..19 (``env.reset(seed=s)``) with the
time limits of the registered environments (200, 200 and 1000 steps).
"""

from __future__ import annotations

import types
from collections.abc import Callable

import numpy as np
import scipy.linalg
from gymnasium.envs.box2d.lunar_lander import heuristic as _lunar_heuristic

from gpc.cartpole import ContinuousCartPoleEnv

# --------------------------------------------------------------------------------------------- pendulum
# Pendulum-v1: theta = 0 is upright, theta_ddot = 3 g / (2 l) sin(theta) + 3 / (m l^2) u with g = 10,
# m = l = 1, dt = 0.05, integrated semi-implicitly (theta_dot first, clipped to +-8, then theta).
_PEND_DT = 0.05
_PEND_A_GRAV = 3.0 * 10.0 / 2.0  # 15 s^-2: gravity term of theta_ddot
_PEND_B_TORQUE = 3.0  # theta_ddot per unit torque
_PEND_MAX_TORQUE = 2.0
# Mechanical energy per unit inertia, E = theta_dot^2 / 2 + 15 cos(theta); E = 15 at rest upright.
_PEND_E_TOP = _PEND_A_GRAV
_PEND_E_DEADBAND = 0.5  # no pumping when |E - E_top| < deadband (avoids bang-bang chatter)
_PEND_CATCH_ANGLE = 0.5  # rad: switch to LQR when |theta| is below this


def _pendulum_gain() -> np.ndarray:
    """Discrete LQR gain for Pendulum-v1 linearised at the top.

    The model is the exact linearisation of the env's semi-implicit Euler step,
    ``w' = w + dt (15 th + 3 u)``, ``th' = th + dt w'``, with ``Q = diag(1, 0.1)`` and ``R = 0.001``,
    i.e. the env's own quadratic cost ``th^2 + 0.1 w^2 + 0.001 u^2``.

    Returns:
        The ``(1, 2)`` gain ``K`` of ``u = -K [theta, theta_dot]``.
    """
    dt, a, b = _PEND_DT, _PEND_A_GRAV, _PEND_B_TORQUE
    A = np.array([[1.0 + a * dt * dt, dt], [a * dt, 1.0]])
    B = np.array([[b * dt * dt], [b * dt]])
    Q = np.diag([1.0, 0.1])
    R = np.array([[0.001]])
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


_PEND_K = _pendulum_gain()


def pendulum_swingup(obs: np.ndarray) -> np.ndarray:
    """Swing-up and balance controller for gymnasium ``Pendulum-v1``.

    Far from the top (``|theta| >= 0.5`` rad) it pumps energy bang-bang: full torque along
    ``theta_dot`` while the energy ``E = theta_dot^2 / 2 + 15 cos(theta)`` is below the upright value 15,
    full torque against it above, nothing within a deadband of 0.5 (``dE/dt = 3 u theta_dot``). Near the
    top it applies the discrete LQR of :func:`_pendulum_gain` (the env's own cost as ``Q``, ``R``),
    saturated at the torque limit.

    Measured return over seeds 0..19 (200 steps): -137.4 ± 91.0 (the spread comes from the random
    initial state; episodes starting near the top score about -1, from the bottom about -240).

    Args:
        obs: ``(cos theta, sin theta, theta_dot)``.

    Returns:
        Torque, ``float64`` array of shape ``(1,)`` in ``[-2, 2]``.
    """
    c, s, w = (float(v) for v in np.asarray(obs, dtype=np.float64).reshape(-1)[:3])
    theta = float(np.arctan2(s, c))
    if abs(theta) < _PEND_CATCH_ANGLE:
        u = -float((_PEND_K @ np.array([theta, w]))[0])
    else:
        energy = 0.5 * w * w + _PEND_A_GRAV * c
        direction = 1.0 if w >= 0.0 else -1.0
        if energy < _PEND_E_TOP - _PEND_E_DEADBAND:
            u = _PEND_MAX_TORQUE * direction
        elif energy > _PEND_E_TOP + _PEND_E_DEADBAND:
            u = -_PEND_MAX_TORQUE * direction
        else:
            u = 0.0
    return np.clip(np.array([u], dtype=np.float64), -_PEND_MAX_TORQUE, _PEND_MAX_TORQUE)


# --------------------------------------------------------------------------------------------- cart-pole
def _cartpole_gain() -> np.ndarray:
    """Discrete LQR gain for the continuous Cart-Pole linearised at the upright equilibrium.

    The parameters are read from :class:`gpc.cartpole.ContinuousCartPoleEnv`. Linearising its equations
    of motion at ``theta = theta_dot = 0`` with the force ``F`` (N) as input gives, with
    ``M = m_cart + m_pole`` and ``d = l (4/3 - m_pole / M)``::

        theta_ddot = (g theta - F / M) / d
        x_ddot     = F / M - m_pole l theta_ddot / M

    which is discretised exactly as the env integrates it (explicit Euler, ``A_d = I + tau A``,
    ``B_d = tau B``). Weights: ``Q = diag(1, 1, 10, 1)`` on ``(x, x_dot, theta, theta_dot)`` (the pole
    angle matters most) and ``R = 0.1`` on the force in N, which keeps the force mostly below the 10 N
    limit for the initial states of the env.

    Returns:
        The ``(1, 4)`` gain ``K`` of ``F = -K [x, x_dot, theta, theta_dot]``.
    """
    env = ContinuousCartPoleEnv()
    g, mp, length, tau = env.gravity, env.masspole, env.length, env.tau
    total = env.total_mass
    d = length * (4.0 / 3.0 - mp / total)
    A = np.zeros((4, 4))
    B = np.zeros((4, 1))
    A[0, 1] = 1.0
    A[2, 3] = 1.0
    A[3, 2] = g / d
    B[3, 0] = -1.0 / (total * d)
    A[1, 2] = -mp * length * A[3, 2] / total
    B[1, 0] = 1.0 / total - mp * length * B[3, 0] / total
    Ad = np.eye(4) + tau * A
    Bd = tau * B
    Q = np.diag([1.0, 1.0, 10.0, 1.0])
    R = np.array([[0.1]])
    P = scipy.linalg.solve_discrete_are(Ad, Bd, Q, R)
    return np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)


_CARTPOLE_K = _cartpole_gain()
_CARTPOLE_FORCE_MAG = 10.0


def cartpole_lqr(obs: np.ndarray) -> np.ndarray:
    """LQR balance controller for the continuous Cart-Pole (:mod:`gpc.cartpole`).

    Computes the force ``u = -K obs`` with the gain of :func:`_cartpole_gain`
    (``Q = diag(1, 1, 10, 1)``, ``R = 0.1``) and returns the normalised action ``clip(u / 10, -1, 1)``.

    Measured return over seeds 0..19 (TimeLimit 200): 200.0 ± 0.0, i.e. never terminates; the cart
    stays within 0.13 m of the centre.

    Args:
        obs: ``(x, x_dot, theta, theta_dot)``.

    Returns:
        Normalised force, ``float64`` array of shape ``(1,)`` in ``[-1, 1]``.
    """
    state = np.asarray(obs, dtype=np.float64).reshape(-1)[:4]
    force = -float((_CARTPOLE_K @ state)[0])
    return np.clip(np.array([force / _CARTPOLE_FORCE_MAG], dtype=np.float64), -1.0, 1.0)


# --------------------------------------------------------------------------------------------- lunar lander
# gymnasium's heuristic(env, s) only reads env.unwrapped.continuous to choose between the discrete and the
# continuous action, so a stand-in object is enough and the reference needs no environment.
_CONTINUOUS_LANDER = types.SimpleNamespace(unwrapped=types.SimpleNamespace(continuous=True))


def lunarlander_heuristic(obs: np.ndarray) -> np.ndarray:
    """Gymnasium's heuristic pilot for ``LunarLander-v3`` with ``continuous=True``.

    Wraps :func:`gymnasium.envs.box2d.lunar_lander.heuristic` (signature ``heuristic(env, s)``; it uses
    ``env`` only to check ``env.unwrapped.continuous``) so that it takes the state alone. It is a PD
    controller: it tilts towards the pad and holds a target altitude proportional to the horizontal
    offset, and once a leg touches only damps the vertical speed.

    Measured return over seeds 0..19 (1000 steps): 282.6 ± 18.7 (min 248.6).

    Args:
        obs: The 8-dimensional lander state (position, velocity, angle, angular velocity, leg contacts).

    Returns:
        ``(main engine, lateral engine)``, ``float64`` array of shape ``(2,)`` in ``[-1, 1]``.
    """
    state = np.asarray(obs, dtype=np.float64).reshape(-1)
    action = np.asarray(_lunar_heuristic(_CONTINUOUS_LANDER, state), dtype=np.float64)
    return np.clip(action, -1.0, 1.0)


REFERENCES: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "pendulum": pendulum_swingup,
    "cartpole": cartpole_lqr,
    "lunarlander": lunarlander_heuristic,
}
