"""Hidden-intention labels of a scene into its sample's columns (schema v2, docs/synthetic.md).

The scene's mode endpoints (world metres) are moved into each agent's own frame, like its future:
A's endpoints into A's frame, B's into B's, so a predicted endpoint of either agent can be compared
with them directly.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from cgtp_data.features.frames import to_agent
from cgtp_data.scene import Scene
from cgtp_data.store.schema import Sample


def with_intention_labels(sample: Sample, scene: Scene) -> Sample:
    """``sample`` with the hidden-intention columns of ``scene`` filled in (unchanged when it has none).

    ``mode_endpoint_xy``: (2 modes, 2 agents, 2) float32, metres; ``[:, 0]`` in agent_a's frame,
    ``[:, 1]`` in agent_b's frame. The scene's A and B are the sample's agent_a and agent_b.
    """
    labels = scene.intention
    if labels is None:
        return sample
    ends = labels.mode_endpoints_xy
    local = np.stack([to_agent(ends[:, 0], sample.agent_a.world_to_agent),
                      to_agent(ends[:, 1], sample.agent_b.world_to_agent)], axis=1).astype(np.float32)
    return replace(sample, latent_decision=labels.latent_decision,
                   decision_probability=labels.decision_probability, joint_mode=labels.joint_mode,
                   mode_endpoint_xy=local)
