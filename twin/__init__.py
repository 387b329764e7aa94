"""The digital twin: the paper's model, its environments and the embedded MAVLink vehicle.

Importing `twin` registers the Gymnasium environment `twin/AoI-v0` (`twin.env.AoIEnv`), which
`gymnasium.make` imports on first use.
"""

import gymnasium

ENV_ID = "twin/AoI-v0"

gymnasium.register(id=ENV_ID, entry_point="twin.env:AoIEnv")
