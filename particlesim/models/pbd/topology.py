"""The bodies of a PBD scene and their bonds, built on the host in id order.

A bond is stored at both of its ends, in per-particle slots (``PBD_SLOTS`` of them): the
partner's id (``-1``: empty slot) and the rest length. The slot says the bond's class, the
same at both ends, so both ends use the same compliance:

====== ======================================= ===========================================
slots  rope (particle i)                       cloth (particle (a, b), id = b nu + a)
====== ======================================= ===========================================
0-3    0: i - 1, 1: i + 1 (structural)         (a -/+ 1, b), (a, b -/+ 1) (structural)
4-7    -                                       (a -/+ 1, b -/+ 1), (a +/- 1, b -/+ 1) (shear)
8-11   8: i - 2, 9: i + 2 (bending)            (a -/+ 2, b), (a, b -/+ 2) (bending)
====== ======================================= ===========================================

Bending is a distance constraint across two links (not a dihedral angle): cheap, symmetric,
and the same kind of constraint as the others, so it shares their kernel and their XPBD
multipliers; its rest length is the body's initial (flat, straight) distance.
"""
import numpy as np

from .kernels import PBD_SLOTS

#: the first bending slot: slots below are structural or shear (``[pbd] compliance``), the
#: rest bending (``[pbd] bend_compliance``)
BEND_SLOT0 = 8


def bending_on(s):
    """Whether the body has bending bonds: ``[pbd] bending``, default on for cloth, off for ropes."""
    return bool(s["bending"]) if s["bending"] is not None else s["body"] == "cloth"


def rope_length(s):
    return float(s["length"]) if s["length"] is not None else float(np.linalg.norm(s["end"] - s["start"]))


def body_count(s):
    return int(s["count"]) if s["body"] == "rope" else int(s["nu"]) * int(s["nv"])


def rope(s):
    """``(pos (n, 3), bond (n, K) int64, rest (n, K))``: ``count`` particles evenly from ``start``
    to ``end``, links of ``length / (count - 1)``."""
    n = int(s["count"])
    t = np.arange(n, dtype=np.float64) / (n - 1)
    pos = s["start"][None, :] + t[:, None] * (s["end"] - s["start"])[None, :]
    link = rope_length(s) / (n - 1)
    bond = np.full((n, PBD_SLOTS), -1, np.int64)
    rest = np.zeros((n, PBD_SLOTS))
    i = np.arange(n)
    offsets = [(0, -1, link), (1, 1, link)]
    if bending_on(s):
        offsets += [(BEND_SLOT0, -2, 2 * link), (BEND_SLOT0 + 1, 2, 2 * link)]
    for slot, off, length in offsets:
        j = i + off
        ok = (j >= 0) & (j < n)
        bond[ok, slot] = j[ok]
        rest[ok, slot] = length
    return pos, bond, rest


#: cloth slots: (slot, da, db)
CLOTH_STRUCTURAL = [(0, -1, 0), (1, 1, 0), (2, 0, -1), (3, 0, 1)]
CLOTH_SHEAR = [(4, -1, -1), (5, 1, 1), (6, 1, -1), (7, -1, 1)]
CLOTH_BEND = [(8, -2, 0), (9, 2, 0), (10, 0, -2), (11, 0, 2)]


def cloth(s):
    """``(pos, bond, rest)`` of an ``nu x nv`` sheet on ``origin + a/(nu-1) u + b/(nv-1) v``;
    rest lengths are the initial distances."""
    nu, nv = int(s["nu"]), int(s["nv"])
    b, a = np.mgrid[0:nv, 0:nu]
    a, b = a.ravel(), b.ravel()
    pos = (s["origin"][None, :] + (a / (nu - 1))[:, None] * s["u"][None, :]
           + (b / (nv - 1))[:, None] * s["v"][None, :])
    n = nu * nv
    bond = np.full((n, PBD_SLOTS), -1, np.int64)
    rest = np.zeros((n, PBD_SLOTS))
    slots = list(CLOTH_STRUCTURAL)
    if s["shear"]:
        slots += CLOTH_SHEAR
    if bending_on(s):
        slots += CLOTH_BEND
    for slot, da, db in slots:
        aa, bb = a + da, b + db
        ok = (aa >= 0) & (aa < nu) & (bb >= 0) & (bb < nv)
        j = bb * nu + aa
        bond[ok, slot] = j[ok]
        rest[ok, slot] = np.linalg.norm(pos[j[ok]] - pos[ok], axis=1)
    return pos, bond, rest


def build(s):
    """The scene's body: ``(pos, bond, rest)``, particles in id order."""
    return rope(s) if s["body"] == "rope" else cloth(s)


def default_pins(s):
    if s["body"] == "rope":
        return [0, int(s["count"]) - 1]
    return [0, int(s["nu"]) - 1]


def pin_indices(s):
    """The pinned particles' indices (ascending, negative ones resolved)."""
    n = body_count(s)
    pins = s["pins"] if s["pins"] is not None else default_pins(s)
    return sorted({p % n for p in pins})


def longest_bond(s):
    _, bond, rest = build(s)
    return float(rest[bond >= 0].max()) if np.any(bond >= 0) else 0.0


def link_length(s):
    """The shortest structural rest length (the default radius is half of it)."""
    if s["body"] == "rope":
        return rope_length(s) / (int(s["count"]) - 1)
    du = float(np.linalg.norm(s["u"])) / (int(s["nu"]) - 1)
    dv = float(np.linalg.norm(s["v"])) / (int(s["nv"]) - 1)
    return min(du, dv)


def bond_strain(h):
    """Relative elongation ``(|x_a - x_b| - L) / L`` of every bond of the host arrays ``h``
    (``pos (n, 3)``, ``id``, ``pbd_bond (n, K)``, ``pbd_rest (n, K)``; any row order), each bond
    once (at its lower-id end). Partners are found by id."""
    ids = np.asarray(h["id"])
    order = np.argsort(ids, kind="stable")
    bond, rest, pos = np.asarray(h["pbd_bond"]), np.asarray(h["pbd_rest"]), np.asarray(h["pos"], np.float64)
    a, s = np.nonzero((bond >= 0) & (bond > ids[:, None]))
    j = order[np.searchsorted(ids[order], bond[a, s])]
    d = np.linalg.norm(pos[j] - pos[a], axis=1)
    return (d - rest[a, s]) / rest[a, s]
