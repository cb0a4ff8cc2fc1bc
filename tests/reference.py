"""O(N^2) references the fast paths are checked against."""
import numpy as np


def brute_neighbours(pos, cutoff, lo, hi, periodic):
    """List of sets: neighbours j != i with |x_j - x_i| < cutoff (minimum image on periodic axes).

    pos: (n, 3).
    """
    L = np.asarray(hi) - np.asarray(lo)
    out = []
    for i in range(len(pos)):
        d = pos - pos[i]
        for a in range(3):
            if periodic[a]:
                d[:, a] -= L[a] * np.round(d[:, a] / L[a])
        r2 = (d ** 2).sum(1)
        r2[i] = np.inf
        out.append(set(np.nonzero(r2 < cutoff * cutoff)[0].tolist()))
    return out
