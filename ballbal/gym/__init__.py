"""``ballbal.gym``: the ball on the plate as a Gymnasium environment, ``BallPlate-v0``.

Importing the package registers ``BallPlate-v0`` (``gymnasium.make("BallPlate-v0")``, and
``gymnasium.make_vec("BallPlate-v0", num_envs=N)`` for the compiled batch of
``vector.BallPlateVectorEnv``). The environment is ``env.BallPlateEnv``; its docstring states
the spaces, the reward and the options. Gymnasium is an optional dependency
(``pip install 'ballbal[gym]'``); nothing else in ballbal imports this package.
"""

from __future__ import annotations

try:
    import gymnasium
except ImportError:  # pragma: no cover - exercised without the extra
    from ballbal.errors import UserError

    raise UserError("ballbal.gym needs Gymnasium: pip install 'ballbal[gym]'") from None

ENV_ID = "BallPlate-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="ballbal.gym.env:BallPlateEnv",
                       vector_entry_point="ballbal.gym.vector:BallPlateVectorEnv")

from ballbal.gym.core import RewardWeights  # noqa: E402
from ballbal.gym.env import BallPlateEnv  # noqa: E402
from ballbal.gym.vector import BallPlateVectorEnv  # noqa: E402

__all__ = ["ENV_ID", "BallPlateEnv", "BallPlateVectorEnv", "RewardWeights"]
