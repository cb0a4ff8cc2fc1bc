"""Checkpoints: the full state of a run in one HDF5 file, written atomically.

Contents: every particle attribute of the live particles (exact bits), the step, the time,
the scene text and overrides it was built from, the backend-independent run options
(precision, substeps), the grid's adaptive state (slots per cell, build after a fallback)
and whatever a model adds (:meth:`Simulation.checkpoint_extra`). Random numbers are
counter-based, so the step *is* the generator state.

A resumed run repeats the uninterrupted one bit for bit on the same backend, precision and
thread count: the state arrays are restored exactly and nothing is recomputed (the
velocity-Verlet forces included).
"""
import os

import h5py
import numpy as np

FORMAT = "particlesim-checkpoint"
VERSION = 1


class CheckpointError(ValueError):
    """A file that is not a readable particlesim checkpoint; the message names the file."""


def save(sim, path):
    """Write ``sim``'s state to ``path`` atomically (a temporary file, then a rename)."""
    path = os.fspath(path)
    tmp = f"{path}.tmp-{os.getpid()}"
    st = sim.state
    host = st.to_host()
    with h5py.File(tmp, "w") as f:
        f.attrs["format"] = FORMAT
        f.attrs["version"] = VERSION
        f.attrs["step"] = sim.step_count
        f.attrs["time"] = sim.time
        f.attrs["precision"] = sim.precision
        f.attrs["model"] = sim.scene["scene"]["model"]
        f.attrs["substeps"] = sim.substeps
        f.attrs["scene_source"] = sim.scene.source
        f.create_dataset("scene_toml", data=sim.scene.text)
        f.create_dataset("overrides", data=np.array(list(sim.scene.overrides), dtype=object),
                         dtype=h5py.string_dtype())
        g = f.create_group("state")
        g.attrs["n"] = st.n
        for name, a in host.items():
            g.create_dataset(name, data=a)
        if sim.grid is not None:
            gg = f.create_group("grid")
            gg.attrs["build"] = sim.grid.build_kind
            gg.attrs["max_per_cell"] = sim.grid.max_per_cell
        extra = f.create_group("extra")
        for k, v in sim.checkpoint_extra().items():
            extra.create_dataset(k, data=v)
        f.flush()
        os.fsync(f.id.get_vfd_handle())
    os.replace(tmp, path)


def load(path, backend="cpu", **kw):
    """Rebuild the Simulation a checkpoint holds, on ``backend``."""
    from .scene import scene_from_text
    from .simulation import make_simulation

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        f = h5py.File(path, "r")
    except OSError:
        raise CheckpointError(f"{path}: not an HDF5 file (corrupt or not a checkpoint)") from None
    with f:
        if f.attrs.get("format") != FORMAT:
            raise CheckpointError(f"{path}: not a particlesim checkpoint (no '{FORMAT}' format attribute)")
        if int(f.attrs["version"]) > VERSION:
            raise CheckpointError(f"{path}: checkpoint version {f.attrs['version']} is newer than this "
                                  f"particlesim ({VERSION})")
        text = f["scene_toml"][()]
        text = text.decode() if isinstance(text, bytes) else str(text)
        overrides = [o.decode() if isinstance(o, bytes) else str(o) for o in f["overrides"][()]]
        source = str(f.attrs["scene_source"])
        scene = scene_from_text(text, source, overrides)
        sim = make_simulation(scene, backend=backend, precision=str(f.attrs["precision"]),
                              substeps=int(f.attrs["substeps"]), **kw)
        g = f["state"]
        n = int(g.attrs["n"])
        arrays = {k: g[k][()] for k in g}
        missing = set(sim.state.names) - set(arrays)
        if missing:
            raise CheckpointError(f"{path}: state lacks attributes {sorted(missing)}")
        if "grid" in f and sim.grid is not None:
            if f["grid"].attrs["build"] != sim.grid.build_kind:
                sim.grid._switch_to_sort()
            sim.grid.max_per_cell = max(sim.grid.max_per_cell, int(f["grid"].attrs["max_per_cell"]))
            if sim.grid.slots is not None:
                sim.grid.slots = sim.be.zeros(sim.grid.n_hash * sim.grid.max_per_cell, np.int32)
        sim.state.set(n, **{k: arrays[k] for k in sim.state.names})
        sim.step_count = int(f.attrs["step"])
        sim.time = float(f.attrs["time"])
        sim.restore_extra({k: f["extra"][k][()] for k in f["extra"]})
    return sim
