"""Cellular growth (Klemmt's "Cellular Design"): the neighbour rules as kernels of the one set.

One pair pass per step on the shared grid (the 27-cell loop, ``pair_init = cell_init``,
``pair_term = cell_term``) gives every cell, from its neighbours ``j`` within the grid cutoff
(``r = x_j - x_k``, ``r = |r|``, ``n = r / r``, ``d`` the intended distance):

- repel, for ``r < d``:                  ``v += w_rep (r - d) / d n``   (away from j)
- attract, for ``d <= r < r_att``:       ``v += w_att (r - d) / d n``   (toward j)
- the neighbour count and centroid, over ``r < r_nbr`` (for division)
- the 3 nearest neighbours (:func:`cell_knn3_push`, a k-nearest query with k = 3, written
  once; ties broken by id, so the choice does not depend on the iteration order), and from
  them the planarity pull ``v += w_plan (r_1 . m) / d m`` along the unit normal ``m`` of the
  plane through the 3 neighbours: toward the plane, zero on it (Klemmt's rule; with
  ``planarity_target = "centroid"`` along the same normal toward the centroid of all the
  neighbours within r_nbr instead); the 3 neighbours count only when their triangle is not
  thin (:data:`CELL_MIN_SIN`).

The motion is overdamped (Klemmt, Lomas): the summed rule velocity ``v`` (length/time) is the
velocity, ``x += v dt``. Weights are speeds (length/time), lengths in the scene's units.

Model parameters ``mp`` (real array, :data:`CELL_MP_N` entries)::

    [d, w_rep, w_att, r_att^2, r_nbr^2, w_plan, dims (2 or 3), target (0 plane, 1 centroid)]

Neighbour data ``data = (pos (3, n), id (n,))`` in the grid's iteration order, and with the
nutrient rule ``(pos, id, nutrient (n,))``: then ``cell_nut_init`` / ``cell_nut_term`` are
bound instead and ``k_cell_pass_nut`` also sums each cell's exchange with its neighbours
(``k_cell_feed`` applies it with the source and consumption; ``k_cell_want_nut`` gates division
on the threshold, ``k_cell_split_nut`` halves the parent's nutrient with its daughter). A
scene without the rule compiles none of these and stores no nutrient.
"""
from ...backend.registry import device, kernel

CELL_MP_D = 0
CELL_MP_REP = 1
CELL_MP_ATT = 2
CELL_MP_ATT2 = 3
CELL_MP_NBR2 = 4
CELL_MP_PLAN = 5
CELL_MP_DIMS = 6
CELL_MP_TARGET = 7
CELL_MP_N = 8

#: the smallest sine of the angle between two edges of the 3 nearest for their plane to count
CELL_MIN_SIN = 0.2
#: the distance of an empty k-nearest slot (any real pair is nearer)
CELL_FAR = 1e30
#: random-number purposes of this model (kernels/random.py streams)
CELL_PR_DIVIDE = 41
CELL_PR_DIRECTION = 42

# division parameters: mpd (real) and ipd (int64)
CELL_DP_PROB = 0       # probability of a ready boundary cell dividing in one step
CELL_DP_HALF = 1       # daughter offset (d / 2)
CELL_DP_N = 2
CELL_DI_NMIN = 0       # boundary: nmin <= neighbours <= nmax
CELL_DI_NMAX = 1
CELL_DI_COOL = 2       # steps between a cell's divisions (and from its birth)
CELL_DI_DIMS = 3
CELL_DI_OUTWARD = 4    # 1: outward from the neighbours' centroid, 0: random
CELL_DI_N = 5


# -- the k-nearest query (k = 3) ---------------------------------------------------------------

@device
def cell_before(r2, jid, d, did):
    """(r2, jid) sorts before (d, did): nearer, or as near with the smaller id."""
    return (r2 < d) or (r2 == d and jid < did)


@device
def cell_knn3_init(k, data, mp):
    far = real(CELL_FAR)  # noqa: F821
    z = real(0.0)  # noqa: F821
    return (far, z, z, z, -1, far, z, z, z, -1, far, z, z, z, -1)


@device
def cell_knn3_push(a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12, a13, a14, r2, rx, ry, rz, jid):
    """The 3 nearest ``(d2_1, rx_1, ry_1, rz_1, id_1, ... id_3)`` (sorted by squared distance,
    then id) after offering a neighbour at squared distance ``r2``, offset ``r``, id ``jid``.
    The offset is kept, not an index, so the plane is right across periodic boundaries and
    for ghosts alike."""
    if not cell_before(r2, jid, a10, a14):
        return (a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12, a13, a14)
    if not cell_before(r2, jid, a5, a9):
        return (a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, r2, rx, ry, rz, jid)
    if not cell_before(r2, jid, a0, a4):
        return (a0, a1, a2, a3, a4, r2, rx, ry, rz, jid, a5, a6, a7, a8, a9)
    return (r2, rx, ry, rz, jid, a0, a1, a2, a3, a4, a5, a6, a7, a8, a9)


@device
def cell_knn3_term(a, k, j, rx, ry, rz, r2, data, mp):
    """The k-nearest query (k = 3) as a pair term: ``a`` as :func:`cell_knn3_push` keeps it."""
    return cell_knn3_push(a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8], a[9], a[10], a[11], a[12],
                          a[13], a[14], r2, rx, ry, rz, data[1][j])


@kernel
def k_cell_knn3(i, gp, gi, grid, order, data, mp, out):
    """out[:, owner(i)] = the ids of entry i's 3 nearest neighbours (-1 where it has fewer);
    with ``pair_init``/``pair_term`` bound to :func:`cell_knn3_init` / :func:`cell_knn3_term`."""
    a = pair_sum(i, gp, gi, grid, data, mp)  # noqa: F821
    o = grid_owner(order, i)  # noqa: F821
    out[0, o] = a[4]
    out[1, o] = a[9]
    out[2, o] = a[14]


@device
def cell_plane_pull(d3, x1, y1, z1, x2, y2, z2, x3, y3, z3, tx, ty, tz, mp):
    """The planarity velocity (3-tuple) from the 3 nearest neighbours' offsets ``r_1, r_2, r_3``
    (``d3``: the third one's squared distance, :data:`CELL_FAR` if there are fewer than 3):
    ``w_plan (t . m) / d m`` with ``m`` the unit normal of their plane and ``t`` a target
    offset: ``r_1`` (any point of the plane: the pull toward the plane) or the centroid of
    all the neighbours (the pull along the plane's normal toward that centroid); zero with
    fewer than 3 neighbours or when their triangle is too thin (an edge angle with sine below
    :data:`CELL_MIN_SIN`)."""
    z = real(0.0)  # noqa: F821
    if d3 >= real(CELL_FAR):  # noqa: F821
        return (z, z, z)
    ax = x2 - x1
    ay = y2 - y1
    az = z2 - z1
    bx = x3 - x1
    by = y3 - y1
    bz = z3 - z1
    mx = ay * bz - az * by
    my = az * bx - ax * bz
    mz = ax * by - ay * bx
    mm = mx * mx + my * my + mz * mz
    la = ax * ax + ay * ay + az * az
    lb = bx * bx + by * by + bz * bz
    # nearly collinear neighbours leave the normal to their noise, which tilts it by that noise
    # over the sine of the angle between the edges: they count only above CELL_MIN_SIN
    if not (mm > real(CELL_MIN_SIN * CELL_MIN_SIN) * la * lb):  # noqa: F821
        return (z, z, z)
    inv = real(1.0) / math.sqrt(mm)  # noqa: F821
    mx *= inv
    my *= inv
    mz *= inv
    c = mp[CELL_MP_PLAN] * (tx * mx + ty * my + tz * mz) / mp[CELL_MP_D]
    return (c * mx, c * my, c * mz)


# -- the rules' pair term ------------------------------------------------------------------------

@device
def cell_init(k, data, mp):
    """``(vx, vy, vz, sx, sy, sz, count)`` of the rules, then the 3 nearest (15 entries)."""
    z = real(0.0)  # noqa: F821
    far = real(CELL_FAR)  # noqa: F821
    return (z, z, z, z, z, z, 0, far, z, z, z, -1, far, z, z, z, -1, far, z, z, z, -1)


@device
def cell_term(a, k, j, rx, ry, rz, r2, data, mp):
    """Repel / attract velocity, the neighbour count and offset sum, and the 3 nearest."""
    d = mp[CELL_MP_D]
    vx = a[0]
    vy = a[1]
    vz = a[2]
    if r2 < mp[CELL_MP_ATT2]:
        r = math.sqrt(r2)  # noqa: F821
        w = mp[CELL_MP_REP] if r < d else mp[CELL_MP_ATT]
        if r > real(0.0):  # noqa: F821
            c = w * (r - d) / (d * r)
            vx += c * rx
            vy += c * ry
            vz += c * rz
    sx = a[3]
    sy = a[4]
    sz = a[5]
    cnt = a[6]
    if r2 < mp[CELL_MP_NBR2]:
        sx += rx
        sy += ry
        sz += rz
        cnt += 1
    q = cell_knn3_push(a[7], a[8], a[9], a[10], a[11], a[12], a[13], a[14], a[15], a[16], a[17], a[18], a[19],
                       a[20], a[21], r2, rx, ry, rz, data[1][j])
    return (vx, vy, vz, sx, sy, sz, cnt, q[0], q[1], q[2], q[3], q[4], q[5], q[6], q[7], q[8], q[9], q[10],
            q[11], q[12], q[13], q[14])


@device
def cell_store(o, b, mp, vel, nbr, outv):
    """Write cell o's results from its pass accumulator ``b`` (:func:`cell_init`'s first 22
    entries): ``vel[:, o]`` = the rules' velocity, ``nbr[o]`` = neighbours within r_nbr,
    ``outv[:, o]`` = x_o minus their centroid (0 if none). In 2-D (``mp[CELL_MP_DIMS] = 2``)
    the velocity has no z part."""
    cnt = b[6]
    tx = b[8]
    ty = b[9]
    tz = b[10]
    if mp[CELL_MP_TARGET] > real(0.5) and cnt > 0:  # noqa: F821
        inv = real(1.0) / real(cnt)  # noqa: F821
        tx = b[3] * inv
        ty = b[4] * inv
        tz = b[5] * inv
    p = cell_plane_pull(b[17], b[8], b[9], b[10], b[13], b[14], b[15], b[18], b[19], b[20], tx, ty, tz, mp)
    vel[0, o] = b[0] + p[0]
    vel[1, o] = b[1] + p[1]
    vz = b[2] + p[2]
    if mp[CELL_MP_DIMS] < real(2.5):  # noqa: F821
        vz = real(0.0)  # noqa: F821
    vel[2, o] = vz
    nbr[o] = cnt
    if cnt > 0:
        inv = real(1.0) / real(cnt)  # noqa: F821
        outv[0, o] = -b[3] * inv
        outv[1, o] = -b[4] * inv
        outv[2, o] = -b[5] * inv
    else:
        outv[0, o] = real(0.0)  # noqa: F821
        outv[1, o] = real(0.0)  # noqa: F821
        outv[2, o] = real(0.0)  # noqa: F821


@kernel
def k_cell_pass(i, gp, gi, grid, order, data, mp, vel, nbr, outv):
    """The step's neighbour pass, for entry i (owner o): :func:`cell_store`."""
    b = pair_sum(i, gp, gi, grid, data, mp)  # noqa: F821
    cell_store(grid_owner(order, i), b, mp, vel, nbr, outv)  # noqa: F821


# -- the nutrient rule (Lomas; compiled only into scenes that enable it) ---------------------------
#
# A second pair term, bound instead of cell_term when [nutrient] enabled = true: the same rules
# plus a 23rd accumulator entry, sum over neighbours j within r_nbr of (c_j - c_k), with
# ``data = (pos, id, nutrient)``. The pair (k, j) contributes c_j - c_k to k and c_k - c_j to j
# (the same magnitude: the neighbour relation and the rounded difference are symmetric), so the
# exchange D dt (c_j - c_k) conserves the total up to rounding.

@device
def cell_nut_init(k, data, mp):
    """:func:`cell_init` and the nutrient exchange sum (23 entries)."""
    z = real(0.0)  # noqa: F821
    far = real(CELL_FAR)  # noqa: F821
    return (z, z, z, z, z, z, 0, far, z, z, z, -1, far, z, z, z, -1, far, z, z, z, -1, z)


@device
def cell_nut_term(a, k, j, rx, ry, rz, r2, data, mp):
    """:func:`cell_term` and ``a[22] += c_j - c_k`` for a neighbour within r_nbr."""
    q = cell_term(a, k, j, rx, ry, rz, r2, data, mp)
    f = a[22]
    if r2 < mp[CELL_MP_NBR2]:
        nut = data[2]
        f += nut[j] - nut[k]
    return (q[0], q[1], q[2], q[3], q[4], q[5], q[6], q[7], q[8], q[9], q[10], q[11], q[12], q[13], q[14], q[15],
            q[16], q[17], q[18], q[19], q[20], q[21], f)


@kernel
def k_cell_pass_nut(i, gp, gi, grid, order, data, mp, vel, nbr, outv, lap):
    """:func:`k_cell_pass` and ``lap[o]`` = sum over o's neighbours within r_nbr of c_j - c_o
    (the graph Laplacian of the nutrient, amount)."""
    b = pair_sum(i, gp, gi, grid, data, mp)  # noqa: F821
    o = grid_owner(order, i)  # noqa: F821
    cell_store(o, b, mp, vel, nbr, outv)
    lap[o] = b[22]


# nutrient parameters mn (real)
CELL_NP_DT = 0         # the step
CELL_NP_DIFF = 1       # D, exchange rate with each neighbour (1/time)
CELL_NP_RATE = 2       # source rate (amount/time)
CELL_NP_LIGHT = 3      # 1: the light source (direction in the next 3), 0: constant
CELL_NP_LX = 4
CELL_NP_LY = 5
CELL_NP_LZ = 6
CELL_NP_CONS = 7       # first-order consumption (1/time)
CELL_NP_THR = 8        # division threshold (amount)
CELL_NP_HALFD = 9      # d / 2: the outward offset of full exposure to the light
CELL_NP_N = 10


@device
def cell_nut_source(i, mn, outv):
    """Nutrient made by cell i per unit time: ``rate`` (constant), or for the light source
    ``rate clamp(u . l / (d / 2), 0, 1)`` with ``u`` the cell's offset from its neighbours'
    centroid (its open side: a rim cell's points off the rim, a bump's off its convex face,
    about d / 2 long at a rim) and ``l`` the unit light direction."""
    s = mn[CELL_NP_RATE]
    if mn[CELL_NP_LIGHT] > real(0.5):  # noqa: F821
        e = outv[0, i] * mn[CELL_NP_LX] + outv[1, i] * mn[CELL_NP_LY] + outv[2, i] * mn[CELL_NP_LZ]
        e = e / mn[CELL_NP_HALFD]
        e = min(max(e, real(0.0)), real(1.0))  # noqa: F821
        s = s * e
    return s


@kernel
def k_cell_feed(i, mn, nut, lap, outv):
    """Explicit nutrient step of cell i: ``c += dt (D lap + source - consumption c)``."""
    c = nut[i]
    nut[i] = c + mn[CELL_NP_DT] * (mn[CELL_NP_DIFF] * lap[i] + cell_nut_source(i, mn, outv) - mn[CELL_NP_CONS] * c)


@kernel
def k_cell_want_nut(i, seed, step, mpd, ipd, ids, nbr, born, nut, mn, want):
    """:func:`k_cell_want`, and only with at least the threshold nutrient (``nut[i] >= thr``)."""
    w = 0
    if nut[i] >= mn[CELL_NP_THR]:
        w = cell_ready(i, seed, step, mpd, ipd, ids, nbr, born)
    want[i] = w


@kernel
def k_cell_split_nut(i, n, births, want, off, nut):
    """Each of the first ``births`` dividing cells i gives half its nutrient to its daughter (slot
    ``n + off[i]``, as :func:`k_cell_divide` placed it); halving is exact, so the two halves sum
    to the parent's amount."""
    if want[i] != 0 and off[i] < births:
        h = real(0.5) * nut[i]  # noqa: F821
        nut[n + off[i]] = h
        nut[i] = nut[i] - h


@kernel
def k_cell_move(i, pos, vel, ip, bc):
    """Overdamped step: ``x += v dt`` (``ip[0] = dt``), then the box's boundaries (walls clamp
    the centre, periodic axes wrap; ``ip``/``bc`` as in kernels/integrate.py)."""
    dt = ip[0]
    for a in range(3):
        x = pos[a, i] + vel[a, i] * dt
        x, v = boundary_axis(x, vel[a, i], real(0.0), ip[6 + a], ip[9 + a], bc[a], real(0.0))  # noqa: F821
        pos[a, i] = x


# -- division ------------------------------------------------------------------------------------

@device
def cell_ready(i, seed, step, mpd, ipd, ids, nbr, born):
    """1 when cell i divides this step (before the maximum count): a boundary cell
    (``nmin <= nbr[i] <= nmax``), ready (``step - born[i] >= cool-down steps``), and its draw
    from the counter-based generator (its id, the step) below the per-step probability; else 0."""
    c = nbr[i]
    if c >= ipd[CELL_DI_NMIN] and c <= ipd[CELL_DI_NMAX] and step - born[i] >= ipd[CELL_DI_COOL]:
        if rand_uniform(seed, ids[i], CELL_PR_DIVIDE, step, 0) < mpd[CELL_DP_PROB]:  # noqa: F821
            return 1
    return 0


@kernel
def k_cell_want(i, seed, step, mpd, ipd, ids, nbr, born, want):
    """want[i] = :func:`cell_ready` (1: cell i divides this step, before the maximum count)."""
    want[i] = cell_ready(i, seed, step, mpd, ipd, ids, nbr, born)


@kernel
def k_cell_candidates(i, want, off, ids, out):
    """out[off[i]] = ids[i] for every dividing cell i: the parents' ids, in slot order."""
    if want[i] != 0:
        out[off[i]] = ids[i]


@kernel
def k_cell_divide(i, n, seed, step, next_id, births, use_g, gidx, want, off, mpd, ipd, pos, vel, ids, gen,
                  born, outv):
    """Place the daughter of each dividing cell i among the first ``births`` candidates: slot
    ``n + off[i]``, id ``next_id + g`` with ``g`` the parent's place among all of this step's
    dividing parents in id order (``off[i]`` serially, ``gidx[off[i]]`` under MPI), at
    ``d / 2`` from the parent along the unit vector from the neighbours' centroid to the
    parent (``outv``), or along a random direction (counter-based: parent id, step) when
    asked or when the parent sits on the centroid (within 1e-6 d)."""
    if want[i] == 0:
        return
    q = off[i]
    if q >= births:
        return
    g = q
    if use_g != 0:
        g = gidx[q]
    half = mpd[CELL_DP_HALF]
    ux = outv[0, i]
    uy = outv[1, i]
    uz = outv[2, i]
    if ipd[CELL_DI_DIMS] == 2:
        uz = real(0.0)  # noqa: F821
    ll = ux * ux + uy * uy + uz * uz
    tiny = real(2e-6) * half  # noqa: F821
    if ipd[CELL_DI_OUTWARD] == 0 or not (ll > tiny * tiny):
        pid = ids[i]
        ux = rand_normal(seed, pid, CELL_PR_DIRECTION, step, 0)  # noqa: F821
        uy = rand_normal(seed, pid, CELL_PR_DIRECTION, step, 1)  # noqa: F821
        uz = rand_normal(seed, pid, CELL_PR_DIRECTION, step, 2)  # noqa: F821
        if ipd[CELL_DI_DIMS] == 2:
            uz = real(0.0)  # noqa: F821
        ll = ux * ux + uy * uy + uz * uz
        if not (ll > real(0.0)):  # noqa: F821
            ux = real(1.0)  # noqa: F821
            ll = real(1.0)  # noqa: F821
    c = half / math.sqrt(ll)  # noqa: F821
    s = n + q
    pos[0, s] = pos[0, i] + c * ux
    pos[1, s] = pos[1, i] + c * uy
    pos[2, s] = pos[2, i] + c * uz
    vel[0, s] = real(0.0)  # noqa: F821
    vel[1, s] = real(0.0)  # noqa: F821
    vel[2, s] = real(0.0)  # noqa: F821
    ids[s] = next_id + g
    gen[i] = gen[i] + 1
    gen[s] = gen[i]
    born[i] = step
    born[s] = step
