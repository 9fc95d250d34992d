"""The shipped controllers as a Gymnasium policy, seeing only the observation.

:class:`ShippedControllerPolicy` rebuilds, from the observation alone, what the
platform's control step does: each new measurement (recognised by its capture
time, now minus its age) goes into the scenario's estimator, whose estimate the
scenario's controller turns into desired forces -- the ``action="force"`` of
:class:`magman.envs.platform.PlatformEnv`.  The estimator is told the forces
the policy asked for (the allocation's achieved force is below the agent).
"""

from __future__ import annotations

import numpy as np

from magman.measurement import Measurement
from magman.step import build_estimator, control_context


class ShippedControllerPolicy:
    """Estimator + the scenario's controller as ``action = policy(obs)``.

    Parameters
    ----------
    env : PlatformEnv
        The (unwrapped) environment, with ``action="force"``; read for its
        scenario and tick only.
    """

    def __init__(self, env) -> None:
        if env.action_mode != "force":
            raise ValueError("ShippedControllerPolicy acts with forces (action='force')")
        self.env = env
        s = env.scenario
        self.n = s.initial.n_balls
        self.dt = env.dt
        self.estimator = build_estimator(s, env.surface)
        self.controller = s.controller_class(s.controller, control_context(s, env.surface))
        self.k = 0
        self.last_capture = None
        self.applied = np.zeros((self.n, 2))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Desired forces (2B,) [N] for this tick."""
        t = self.k * self.dt
        meas = obs[:2 * self.n].reshape(self.n, 2)
        capture = t - float(obs[2 * self.n])
        new = []
        if self.k > 0 and (self.last_capture is None or capture > self.last_capture + 1e-9):
            new = [Measurement(capture_s=capture, delivery_s=t, positions_m=meas.copy())]
            self.last_capture = capture
        est = self.estimator.update(t, new, self.applied)
        f = np.asarray(self.controller.compute(t, est), dtype=float)
        lim = self.env.force_limit
        f = np.clip(np.nan_to_num(f), -lim, lim)
        self.applied = f
        self.k += 1
        return f.ravel()
