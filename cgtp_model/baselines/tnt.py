"""The TNT baseline (marginal goal-oriented prediction), built from the CGTP modules.

Same GoINet encoder; goals predicted independently per agent (two marginal CGPNet heads, no
query); top 5 each, the 25 combinations scored by the product of the marginal probabilities; each
trajectory completed by GTFNet without seeing the other agent (``interactive=False``). It trains
with L_A^g, L_B^g (marginal) and L_traj; there is no joint loss (pairs are not scored jointly).
"""

from __future__ import annotations

from cgtp_data.store.schema import StoreDims
from cgtp_model.config import LossConfig, ModelConfig
from cgtp_model.model import CGTPModel


class TNTModel(CGTPModel):
    """CGTP with the conditional query and the rollout interaction switched off."""

    def __init__(self, dims: StoreDims, config: ModelConfig, loss: LossConfig) -> None:
        super().__init__(dims, config, loss, conditional=False, interactive=False)
