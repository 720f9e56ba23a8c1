"""sfcomp for Python: successor-feature composition on sfcomp's robots.

- Gymnasium environments ``sfcomp/Pointmass2D-v0``, ``sfcomp/Pointer2D-v0``
  and ``sfcomp/Pointmass3D-v0`` (registered on import), with the feature set
  and the task weights as keyword arguments: ``gymnasium.make(
  "sfcomp/Pointmass2D-v0", features="regular", task="eval-nav")``.
- :class:`VectorEnv`: N robots stepped in Rust in one call, numpy in and out.
- :func:`load`: a blob (``sfcomp export``) as a :class:`Model` with
  ``act(obs, w, rule=..., mode=...)``, batched over rows, for every rule and
  for SAC blobs: the very code ``sfcomp act`` and the robots run.
- :func:`read_run`: a run folder's config and metrics as dicts.
"""

from . import _core, render
from .envs import SfcompEnv, VectorEnv
from .model import Model, load
from .runs import read_run

__all__ = ["SfcompEnv", "VectorEnv", "Model", "load", "read_run", "ENV_IDS"]

#: Gymnasium id -> sfcomp robot name.
ENV_IDS = {
    "sfcomp/Pointmass2D-v0": "pointmass2d",
    "sfcomp/Pointer2D-v0": "pointer2d",
    "sfcomp/Pointmass3D-v0": "pointmass3d",
}


def _register():
    import gymnasium

    for env_id, robot in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point="sfcomp.envs:SfcompEnv",
                kwargs={"robot": robot},
                vector_entry_point="sfcomp.envs:VectorEnv",
            )


_register()
