"""Continuous-action Cart-Pole, the variant used by the COACH-gym code.

This is the environment of ``gym/envs/classic_control/continuous_cartpole.py`` in
`COACH-gym <https://github.com/rperezdattari/COACH-gym>`_ (Pérez-Dattari and Celemin), the Python
implementation of COACH (COrrective Advice Communicated by Humans; Celemin and Ruiz-del-Solar, 2015/2018),
ported to the gymnasium API. Compared with gymnasium's classic ``CartPole``:

* the action is continuous, ``Box(-1, 1, shape=(1,))``, and the force on the cart is ``10 * a``;
* the pole may tilt up to 40 degrees (instead of 12) before the episode terminates.

The dynamics (Barto, Sutton and Anderson, 1983; explicit Euler with ``tau = 0.02`` s), the reward
(``+1`` per step, including the terminating one), the initial state distribution and the pygame rendering
are those of gymnasium's :class:`gymnasium.envs.classic_control.cartpole.CartPoleEnv`. The environment has no
time limit of its own: wrap it in :class:`gymnasium.wrappers.TimeLimit` (the registration uses 200 steps).
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import logger, spaces
from gymnasium.error import DependencyNotInstalled


class ContinuousCartPoleEnv(gym.Env[np.ndarray, np.ndarray]):
    """Cart-Pole balancing with a continuous force on the cart.

    Observation: ``float32`` array ``(x, x_dot, theta, theta_dot)``: cart position (m), cart velocity
    (m/s), pole angle from upright (rad, positive clockwise, i.e. leaning right) and pole angular
    velocity (rad/s).

    Action: ``float32`` array of shape ``(1,)`` in ``[-1, 1]``; values outside are clipped. The force
    pushing the cart to the right is ``force_mag * a`` with ``force_mag = 10`` N.

    Reward: ``1.0`` per step, including the step on which the episode terminates.

    Termination: ``|x| > 2.4`` or ``|theta| > 40`` degrees. No truncation inside the environment.

    Attributes:
        gravity: Gravitational acceleration (m/s^2).
        masscart: Mass of the cart (kg).
        masspole: Mass of the pole (kg).
        total_mass: ``masscart + masspole``.
        length: Half the pole's length (m).
        polemass_length: ``masspole * length``.
        force_mag: Force (N) applied for ``a = 1``.
        tau: Integration time step (s).
        theta_threshold_radians: Pole angle beyond which the episode terminates (rad).
        x_threshold: Cart position beyond which the episode terminates (m).
        state: Current state ``(x, x_dot, theta, theta_dot)`` as float64, or ``None`` before reset.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 50}

    def __init__(self, render_mode: str | None = None) -> None:
        """Create the environment.

        Args:
            render_mode: ``None``, ``"human"`` (pygame window) or ``"rgb_array"``.
        """
        self.gravity = 9.8
        self.masscart = 1.0
        self.masspole = 0.1
        self.total_mass = self.masspole + self.masscart
        self.length = 0.5  # actually half the pole's length
        self.polemass_length = self.masspole * self.length
        self.force_mag = 10.0
        self.tau = 0.02  # seconds between state updates
        self.kinematics_integrator = "euler"

        # Angle at which to fail the episode (COACH-gym: 40 degrees instead of 12).
        self.theta_threshold_radians = 40 * 2 * math.pi / 360
        self.x_threshold = 2.4

        # Angle limit set to 2 * theta_threshold_radians so the failing observation is still within bounds.
        high = np.array(
            [
                self.x_threshold * 2,
                np.finfo(np.float32).max,
                self.theta_threshold_radians * 2,
                np.finfo(np.float32).max,
            ],
            dtype=np.float32,
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)

        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        self.render_mode = render_mode

        self.screen_width = 600
        self.screen_height = 400
        self.screen: Any = None
        self.clock: Any = None
        self.isopen = True
        self.state: np.ndarray | None = None
        self.steps_beyond_terminated: int | None = None

    def step(self, action: np.ndarray | float) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Advance the simulation by one time step.

        Args:
            action: Normalised force, an array of shape ``(1,)`` (or a scalar); clipped to ``[-1, 1]``.

        Returns:
            ``(observation, reward, terminated, truncated, info)``; ``truncated`` is always ``False``.
        """
        assert self.state is not None, "Call reset before using step method."
        a = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0], -1.0, 1.0))
        x, x_dot, theta, theta_dot = self.state
        force = self.force_mag * a
        costheta = math.cos(theta)
        sintheta = math.sin(theta)

        # For the interested reader: https://coneural.org/florian/papers/05_cart_pole.pdf
        temp = (force + self.polemass_length * theta_dot**2 * sintheta) / self.total_mass
        thetaacc = (self.gravity * sintheta - costheta * temp) / (
            self.length * (4.0 / 3.0 - self.masspole * costheta**2 / self.total_mass)
        )
        xacc = temp - self.polemass_length * thetaacc * costheta / self.total_mass

        # Explicit Euler.
        x = x + self.tau * x_dot
        x_dot = x_dot + self.tau * xacc
        theta = theta + self.tau * theta_dot
        theta_dot = theta_dot + self.tau * thetaacc
        self.state = np.array((x, x_dot, theta, theta_dot), dtype=np.float64)

        terminated = bool(
            x < -self.x_threshold
            or x > self.x_threshold
            or theta < -self.theta_threshold_radians
            or theta > self.theta_threshold_radians
        )

        if not terminated:
            reward = 1.0
        elif self.steps_beyond_terminated is None:
            # Pole just fell!
            self.steps_beyond_terminated = 0
            reward = 1.0
        else:
            if self.steps_beyond_terminated == 0:
                logger.warn(
                    "You are calling 'step()' even though this environment has already returned "
                    "terminated = True. You should always call 'reset()' once you receive "
                    "'terminated = True' -- any further steps are undefined behavior."
                )
            self.steps_beyond_terminated += 1
            reward = 0.0

        if self.render_mode == "human":
            self.render()
        return np.array(self.state, dtype=np.float32), reward, terminated, False, {}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset to a state drawn uniformly in ``[-0.05, 0.05]^4``.

        Args:
            seed: Seed for ``self.np_random`` (``None`` keeps the current generator).
            options: Unused; accepted for API compatibility.

        Returns:
            ``(observation, info)`` with an empty ``info``.
        """
        super().reset(seed=seed)
        self.state = self.np_random.uniform(low=-0.05, high=0.05, size=(4,))
        self.steps_beyond_terminated = None
        if self.render_mode == "human":
            self.render()
        return np.array(self.state, dtype=np.float32), {}

    def render(self) -> np.ndarray | None:
        """Draw the cart and pole with pygame, exactly like gymnasium's ``CartPoleEnv``.

        Returns:
            An ``(400, 600, 3)`` ``uint8`` image in ``"rgb_array"`` mode, otherwise ``None``.

        Raises:
            DependencyNotInstalled: If pygame is not available.
        """
        if self.render_mode is None:
            name = self.spec.id if self.spec is not None else "ContinuousCartPole"
            logger.warn(
                "You are calling render method without specifying any render mode. "
                "You can specify the render_mode at initialization, "
                f'e.g. gym.make("{name}", render_mode="rgb_array")'
            )
            return None

        try:
            import pygame
            from pygame import gfxdraw
        except ImportError as e:
            raise DependencyNotInstalled(
                'pygame is not installed, run `pip install "gymnasium[classic-control]"`'
            ) from e

        if self.screen is None:
            pygame.display.init()
            if self.render_mode == "human":
                self.screen = pygame.display.set_mode((self.screen_width, self.screen_height))
            else:  # mode == "rgb_array"
                self.screen = pygame.Surface((self.screen_width, self.screen_height))
        if self.clock is None:
            self.clock = pygame.time.Clock()

        world_width = self.x_threshold * 2
        scale = self.screen_width / world_width
        polewidth = 10.0
        polelen = scale * (2 * self.length)
        cartwidth = 50.0
        cartheight = 30.0

        if self.state is None:
            return None

        x = self.state

        self.surf = pygame.Surface((self.screen_width, self.screen_height))
        self.surf.fill((255, 255, 255))

        left, right, top, bottom = -cartwidth / 2, cartwidth / 2, cartheight / 2, -cartheight / 2
        axleoffset = cartheight / 4.0
        cartx = x[0] * scale + self.screen_width / 2.0  # MIDDLE OF CART
        carty = 100  # TOP OF CART
        cart_coords = [(left, bottom), (left, top), (right, top), (right, bottom)]
        cart_coords = [(c[0] + cartx, c[1] + carty) for c in cart_coords]
        gfxdraw.aapolygon(self.surf, cart_coords, (0, 0, 0))
        gfxdraw.filled_polygon(self.surf, cart_coords, (0, 0, 0))

        left, right, top, bottom = -polewidth / 2, polewidth / 2, polelen - polewidth / 2, -polewidth / 2
        pole_coords = []
        for corner in [(left, bottom), (left, top), (right, top), (right, bottom)]:
            v = pygame.math.Vector2(corner).rotate_rad(-x[2])
            pole_coords.append((v[0] + cartx, v[1] + carty + axleoffset))
        gfxdraw.aapolygon(self.surf, pole_coords, (202, 152, 101))
        gfxdraw.filled_polygon(self.surf, pole_coords, (202, 152, 101))

        gfxdraw.aacircle(self.surf, int(cartx), int(carty + axleoffset), int(polewidth / 2), (129, 132, 203))
        gfxdraw.filled_circle(
            self.surf, int(cartx), int(carty + axleoffset), int(polewidth / 2), (129, 132, 203)
        )

        gfxdraw.hline(self.surf, 0, self.screen_width, carty, (0, 0, 0))

        self.surf = pygame.transform.flip(self.surf, False, True)
        self.screen.blit(self.surf, (0, 0))
        if self.render_mode == "human":
            pygame.event.pump()
            self.clock.tick(self.metadata["render_fps"])
            pygame.display.flip()
            return None
        return np.transpose(np.array(pygame.surfarray.pixels3d(self.screen)), axes=(1, 0, 2))

    def close(self) -> None:
        """Close the pygame window, if any."""
        if self.screen is not None:
            import pygame

            pygame.display.quit()
            pygame.quit()
            self.isopen = False
            self.screen = None
            self.clock = None
