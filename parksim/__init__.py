"""parksim: the parking simulator.

``import parksim`` registers :class:`parksim.env.ParkingEnv` with gymnasium as :data:`ENV_ID`
(``gymnasium.make("ParkSim/Parking-v0")``) without importing gymnasium: if gymnasium is already
imported it registers at once, otherwise right after gymnasium's own import (a one-shot import hook).
The entry point is the string ``"parksim.env:ParkingEnv"``, so the env module loads only at ``make``.
Packages above the simulator add their envs through the entry-point group ``parksim.envs`` (name: the env
id, value: its ``module:Class``), registered the same way.
"""

import sys

ENV_ID = "ParkSim/Parking-v0"


def register_envs() -> None:
    """Register :data:`ENV_ID` with gymnasium (idempotent)."""
    from gymnasium.envs.registration import register, registry

    if ENV_ID not in registry:
        register(id=ENV_ID, entry_point="parksim.env:ParkingEnv")
    from importlib.metadata import entry_points

    for ep in entry_points(group="parksim.envs"):
        if ep.name not in registry:
            register(id=ep.name, entry_point=ep.value)


class _AfterGymnasiumImport:
    """A one-shot ``sys.meta_path`` finder: lets gymnasium import normally, then calls :func:`register_envs`."""

    def find_spec(self, name, path=None, target=None):
        if name != "gymnasium":
            return None
        import importlib.util

        if self in sys.meta_path:
            sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        exec_module = spec.loader.exec_module

        def exec_then_register(module):
            exec_module(module)
            register_envs()

        spec.loader.exec_module = exec_then_register
        return spec


if "gymnasium" in sys.modules:
    register_envs()
elif not any(isinstance(f, _AfterGymnasiumImport) for f in sys.meta_path):
    sys.meta_path.insert(0, _AfterGymnasiumImport())
