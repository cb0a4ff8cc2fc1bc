"""particlesim: particle systems on the CPU (numba prange), CUDA, and MPI slabs.

The main entry points::

    load_scene(name_or_path, overrides)  -> Scene
    Simulation(scene, backend="cpu"|"cuda", precision=None)
    particlesim.io.Trajectory(path)      -> read frames back
"""
__version__ = "0.1.0"

from .scene import Scene, SceneError, builtin_scenes, load_scene  # noqa: E402,F401
from .simulation import Simulation, SimulationError, TimeStepWarning, make_simulation  # noqa: E402,F401
