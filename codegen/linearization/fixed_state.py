"""FS, the fixed-state method (paper Sec. IV-B).

A(x), B(x) (and w(x)) of the state-space form (Eq. 8-9, 16-17) are evaluated at the current state
and held over the horizon, then discretized. No derivatives of the dynamics are needed.
"""
from __future__ import annotations

import numpy as np

from .base import LinearBlock, Linearization


class FixedState(Linearization):
    name = "fs"
    coupled = True
    description = "fixed state: A(x0), B(x0) of the state-space form held over the horizon"
    label = "FS"

    def build_blocks(self, model, x0, u0):
        a, b, w = model.state_space(x0)
        ad, bd, cd = self.discretize(a, b, w)
        r = self.robot
        return [LinearBlock(ad, bd, cd, np.arange(r.n_states), np.arange(r.n_inputs))]
