"""What the DAPG tests share: a shortened assembly task and its demonstrations.

25 grid steps instead of 100 and a few demonstrations, so that every test
runs in seconds.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from dereps.baselines.dapg import DAPG, DAPGConfig
from dereps.skill import synthesize_demos
from dereps.tasks.spec import load_task

# The paper's Eq. 34 (grippers only): the property tests here are about DAPG's
# updates, not about the parts' terms of the default reward.
TASK = dataclasses.replace(load_task("assembly"), n_steps=25, reward_form="eq34")
DEMOS = synthesize_demos(TASK, np.random.default_rng(0), 6)


def make_agent(seed: int = 0, **cfg: object) -> DAPG:
    return DAPG(TASK, DEMOS, DAPGConfig(**cfg), rng=np.random.default_rng(seed))  # type: ignore[arg-type]
