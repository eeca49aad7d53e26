"""InfoPower agent (paper sec. 3): RSSM world model with MI bounds on I(O;Z), variational
empowerment and a dual-updated Lagrangian, Dreamer-style behaviour learning, and the paper's
baselines as configs. Files read like the architecture:

config.py (AgentConfig, VARIANTS) -> networks.py -> rssm.py -> dists.py, bounds.py (NWJ, InfoNCE,
BA, KL), empowerment.py -> world_model.py (Lagrangian, dual update) -> behavior.py (imagination,
lambda-returns, actor-critic) -> agent.py (make, init, update, act, latents).
"""

from mjx_infopower.agents.agent import Agent, TrainState, make
from mjx_infopower.agents.config import DEBUG_OVERRIDES, VARIANTS, AgentConfig, load

__all__ = ["Agent", "AgentConfig", "DEBUG_OVERRIDES", "TrainState", "VARIANTS", "load", "make"]
