"""The paper's two learners on CMACs, batched over independent lanes.

:class:`~armrl.learn.ahc.AHCAgent`
    Adaptive Heuristic Critic with Williams' Gaussian hill-climbing actor
    (section 2.1, Eq. 1-4): ``1 + 2n`` CMACs per lane (``V, mu_1, sigma_1, ...``).
:class:`~armrl.learn.qlearning.QAgent`
    Q-learning with Boltzmann exploration (section 2.2, Eq. 5-6): one CMAC per action
    per joint, ``11 n`` per lane; each joint picks its own action.

Both keep the paper's queue of the last ``K = 5`` states (and actions) of the current
trial (:mod:`armrl.learn.traces`).
"""

from __future__ import annotations

import numpy as np

from armrl.learn.ahc import AHCAgent, AHCConfig
from armrl.learn.qlearning import QAgent, QConfig

AgentConfig = AHCConfig | QConfig
Agent = AHCAgent | QAgent
CONFIGS: dict[str, type[AHCConfig] | type[QConfig]] = {"ahc": AHCConfig, "q": QConfig}


def make_agent(
    config: AgentConfig,
    lower: np.ndarray,
    upper: np.ndarray,
    seeds: np.ndarray,
    continuous: np.ndarray | None = None,
) -> Agent:
    """The learner of ``config`` for an arm with joint limits ``lower``/``upper``, whose
    joints ``continuous`` (without limits) have periodic angles in its CMACs."""
    cls = AHCAgent if isinstance(config, AHCConfig) else QAgent
    return cls(config, lower, upper, seeds, continuous)


def select_lanes(agent: Agent, lanes: np.ndarray) -> Agent:
    """A new agent holding copies of ``agent``'s lanes ``lanes`` (indices may repeat), e.g.
    lane 0's policy replicated once per start state."""
    lanes = np.asarray(lanes, dtype=np.int64)
    new = make_agent(agent.config, agent.lower, agent.upper, agent.seeds[lanes], agent.continuous)
    new.load_state({k: v[lanes] for k, v in agent.state().items()})
    return new
