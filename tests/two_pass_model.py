"""A test-only two-pass model, registered from tests/ with no file under particlesim/ edited.

Pass 1 sums a density ``rho_k = sum_j (1 - r^2/h^2)^3`` (the particle itself included) over
the neighbours within ``h``; pass 2 reads the neighbours' densities (the ghosts' copies
refreshed between the passes under MPI) for a pressure-like repulsion
``f_k = -c sum_j (rho_k + rho_j) (1 - r^2/h^2) r_kj``; symplectic Euler in a walled box.
It is the shape of every SPH/PBF step: a neighbourhood built once, a second pass that
re-gathers without sorting, and a ghost refresh between them.
"""
import numpy as np

from particlesim.backend.registry import device, kernel
from particlesim.engine import Engine
from particlesim.grid import UniformGrid
from particlesim.model_registry import register_model
from particlesim.models.particles import SECTION as PARTICLES, check_particles, initial_particles
from particlesim.scene import nonneg, positive
from particlesim.state import ParticleState, register_attribute

register_attribute("tp_density", 1, role="scratch")   # recomputed every step, refreshed on ghosts


@device
def tp_density_init(k, data, mp):
    return real(1.0)  # noqa: F821  (the particle itself: w(0) = 1)


@device
def tp_density_term(acc, k, j, rx, ry, rz, r2, data, mp):
    q = real(1.0) - r2 * mp[1]  # noqa: F821  (mp[1] = 1 / h^2)
    return acc + q * q * q


@device
def tp_force_init(k, data, mp):
    z = real(0.0)  # noqa: F821
    return (z, z, z)


@device
def tp_force_term(acc, k, j, rx, ry, rz, r2, data, mp):
    rho = data[2]
    c = mp[2] * (rho[k] + rho[j]) * (real(1.0) - r2 * mp[1])  # noqa: F821
    # r = x_j - x_k: the force on k points away from j
    return (acc[0] - c * rx, acc[1] - c * ry, acc[2] - c * rz)


@kernel
def k_tp_density_check(i, rho, out):
    """out[i] = rho[i] (a copy the test reads, exercising a model kernel of its own)."""
    out[i] = rho[i]


@register_model("two_pass_test")
class TwoPassModel(Engine):
    sections = {"particles": PARTICLES,
                "two_pass": {"h": (positive, 0.3), "strength": (nonneg, 1e-3), "max_per_cell": (positive, 32)}}
    frame_names = ("pos", "vel", "id", "tp_density")

    @classmethod
    def check_scene(cls, sc):
        check_particles(sc)

    def setup(self, substeps):
        sc = self.scene
        tp, box = sc["two_pass"], sc["box"]
        self.dt = sc["scene"]["dt"]
        pos, vel, radius, mass, ids = initial_particles(sc)
        n = len(pos)
        self.state = ParticleState(self.be, self.dtype, n, ("pos", "vel", "force", "radius", "inv_mass", "id",
                                                           "tp_density"))
        self.state.set(n, pos=pos, vel=vel, force=np.zeros_like(pos), radius=radius, inv_mass=1.0 / mass, id=ids)
        self.ip, self.bc = self._box_parameters(self.dt)
        h = tp["h"]
        self.mp = self.be.asarray([h, 1.0 / (h * h), tp["strength"]], self.dtype)
        periodic = [b == "periodic" for b in box["boundary"]]
        self.grid = UniformGrid(self.be, self.kernel_set, box["lo"], box["hi"], h, periodic, "sort", "linear",
                                self.dtype, n, int(tp["max_per_cell"]))
        self.passes = 0

    def compute_forces(self):
        with self.ctx.pair_pass(("vel",)) as reuse:
            st = self.state
            arrays = {"pos": st["pos"]}
            ks, gp, table, order, data = self.pair_view(arrays, {"pair_init": "tp_density_init",
                                                                 "pair_term": "tp_density_term"}, reuse=reuse)
            ks.launch("k_pair_scalar", st.n, gp, self.grid.gi, table, order, data, self.mp, st["tp_density"])
            # the ghosts' densities were summed without their own far neighbours: their owners'
            self.ctx.refresh(("tp_density",))
            arrays = {"pos": st["pos"], "vel": st["vel"], "tp_density": st["tp_density"]}
            ks, gp, table, order, data = self.pair_view(arrays, {"pair_init": "tp_force_init",
                                                                 "pair_term": "tp_force_term"}, again=True)
            ks.launch("k_pair_force", st.n, gp, self.grid.gi, table, order, data, self.mp, st["force"])
            self.passes += 2

    def _step_once(self):
        self.compute_forces()
        st = self.state
        self.ks.launch("k_symplectic_euler", st.n, st["pos"], st["vel"], st["force"], st["inv_mass"],
                       st["radius"], self.ip, self.bc)

    def observables(self):
        return {"kinetic_energy": self.kinetic_energy(), "particle_count": float(self.state.n)}


def two_pass_scene(n=300, boundary="reflect", seed=3, steps=40, velocity=(0.3, 0.2, 0.25)):
    """A float64 scene of ``n`` soft particles, random in the box, drifting with ``velocity``
    (fast enough to cross slab faces and walls within the tests' 40 steps)."""
    from particlesim.scene import validate
    return validate({"scene": {"model": "two_pass_test", "dt": 0.05, "precision": "float64", "seed": seed,
                               "steps": steps, "check_every": 10},
                     "box": {"lo": [-1.0, -1.0, -1.0], "hi": [1.0, 1.0, 1.0], "boundary": boundary},
                     "particles": {"count": n, "radius": 0.01, "mass": 1.0, "init": "random",
                                   "velocity": list(velocity)},
                     "two_pass": {"h": 0.3, "strength": 2e-3}})
