"""Policy observations in the ego frame, computed from a world state.

`ObservationConfig` sets sizes; `observation_spec(config)` is the one place
that documents every observation's shape, dtype and meaning (copied into each
dataset manifest); `ObservationBuilder.build(world)` computes them.
"""

from stage_sumo.observations.builder import ObservationBuilder
from stage_sumo.observations.spec import ObservationConfig, observation_config_for, observation_spec

__all__ = ["ObservationBuilder", "ObservationConfig", "observation_config_for", "observation_spec"]
