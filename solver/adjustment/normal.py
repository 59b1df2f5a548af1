"""The reduced normal equations of the bundle adjustment.

The unknowns are split into the object points, each a 3x3 block of the normal
matrix, and the *reduced* unknowns: 6 per photo (rotation increment, centre),
the estimated parameters of every camera, and the few points that are coupled
to other points (the ends of scale bars), 3 each.  With

    N = [[V, W], [W^T, U]],   U = diag(U_j)  (3x3 blocks)

the points are eliminated (Schur complement):

    S = V - W U^-1 W^T,   S d_red = g_red - W U^-1 g_pt,   d_j = U_j^-1 (g_j - W_j^T d_red)

Everything is built from per-mark products with numpy: point blocks by sparse
summation matrices over the marks sorted by point.  The elimination of point j
couples every pair of its marks (photo-photo blocks), every mark with the
point's camera units (photo-camera blocks) and the camera units among
themselves; a camera unit is the sum over the marks of one point made with one
camera.  ``W U^-1 W^T`` is formed either

* as ONE dense product ``W Y^T`` (W and Y = W U^-1 as dense n1 x 3 n_points
  matrices) when the reduced unknowns are few (a calibration: BLAS does it
  faster than numpy does the pairs), or
* pair by pair with :class:`GroupedProducts`: the pairs are sorted once by the
  block of S they land on (a pair of photos), and each such block is one BLAS
  product of the gathered Y and W blocks side by side, the sum over the pairs
  inside the product.

The pair lists and their sorting are computed once per adjustment, since the
structure does not change.  No Python loop runs over marks or points; the
loops run over the ray count (pair offsets), over photos and over photo pairs.

Conventions: per-mark arrays are in structure order (the eliminated-point
marks first, sorted by point, camera, photo; then the marks of reduced
points).  Residuals ``e`` and Jacobians are already weighted (divided by the
mark's sigma), the step solves ``N d = g`` with ``g = -J^T e``.
"""
from __future__ import annotations

from typing import NamedTuple, Optional

import numpy as np

# scipy (linalg, sparse: 0.3-0.6 s to import) is imported where a large network needs it, not
# here: a small adjustment (a calibration, a ring of photos) runs on numpy alone

CHUNK = 131072  # pairs per vectorised chunk (bounds the temporary memory)
PAIR_CHUNK = 8192  # pairs per chunk of the pair products: the gathered blocks stay in the cache (than 131072:
#                    the Schur complement 5-8 %, the covariance's row sums 1.5x faster; the same sums)
RADIX_MAX = 2 ** 16  # keys below this are sorted by 16-bit radix sorts
DENSE_MAX_ELEMS = 2 ** 23  # largest dense W (n1 x 3 n_points) of the dense elimination
DENSE_FLOP_RATIO = 30.0  # BLAS flops worth one flop of the pair-by-pair products
DAMPING_DIAG_FLOOR = 1e-12  # Marquardt's damping scales the diagonal, at least this (an unobserved unknown)
BLOCK = 512  # rows and columns of the cache-sized blocks of the symmetrisations
UPPER_BLOCK = 128  # ... of the transposed copy of an upper triangle (in the L2 cache: 3x faster than 512)
SPARSE_ABOVE = 3000  # reduced systems larger than this are factored sparse when sparse enough
SPARSE_DENSITY = 0.08  # ... i.e. with at most this share of nonzeros
SPARSE_PIVOT_RTOL = 1e-13  # a sparse factor's pivot below this times the largest: not positive definite
NUMPY_FACTOR_MAX = 400  # reduced systems up to this size are factored by numpy (no scipy import)
SPARSE_SEGMENTS_ABOVE = 20000  # rows from which segment sums are a sparse product (faster; scipy)


class Scatter:
    """Adds blocks ``blocks[p]`` at rows ``rows[p]`` x cols ``cols[p]`` of a dense
    matrix, summing blocks with the same target first (one fancy-index add per
    chunk).  ``rows (P, Lr)``, ``cols (P, Lc)`` index an ``n1 x n1`` matrix; the
    last index ``n1 - 1`` is a sink for padded columns."""

    def __init__(self, rows, cols, n1, chunk=CHUNK):
        self.P = int(rows.shape[0])
        key = rows[:, 0].astype(np.int64) * n1 + cols[:, 0]
        order = np.argsort(key, kind="stable")
        self.order = order
        self.chunks = []
        for s in range(0, self.P, chunk):
            o = order[s:s + chunk]
            k = key[o]
            starts = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
            first = o[starts]
            flat = (rows[first][:, :, None].astype(np.int64) * n1 + cols[first][:, None, :]).ravel()
            summ = None
            if len(starts) < len(o):
                grp = np.cumsum(np.r_[True, k[1:] != k[:-1]]) - 1
                summ = SegmentSum(grp, len(starts))
            self.chunks.append((o, summ, flat))

    def add(self, T, blocks_of, scale=1.0):
        if self.P == 0:
            return
        Tf = T.reshape(-1)
        for items, summ, flat in self.chunks:
            blk = blocks_of(items)
            red = blk.reshape(len(items), -1) if summ is None else summ @ blk.reshape(len(items), -1)
            Tf[flat] += scale * red.reshape(-1)


def dense_rank(values: np.ndarray, n: int) -> tuple[np.ndarray, int]:
    """The rank of every value (in [0, n)) among the distinct values, and their number."""
    present = np.zeros(n, bool)
    present[values] = True
    return (np.cumsum(present) - 1)[values], int(np.count_nonzero(present))


def pair_order(ka: np.ndarray, kb: np.ndarray, na: int, nb: int) -> tuple[np.ndarray, np.ndarray]:
    """The stable order of pairs sorted by (ka, kb) (ka in [0, na), kb in [0, nb)), and
    the combined keys in that order: ONE 16-bit radix sort of the combined key when
    na nb fits 16 bits (a few hundred photos: 5x faster than a merge sort of a
    64-bit key), else two (minor, then major) when both fit, else the merge sort."""
    key = ka.astype(np.int64) * nb + kb
    if na * nb <= RADIX_MAX:
        order = np.argsort(key.astype(np.uint16), kind="stable")
    elif max(na, nb) <= RADIX_MAX:
        o = np.argsort(kb.astype(np.uint16), kind="stable")
        order = o[np.argsort(ka.astype(np.uint16)[o], kind="stable")]
    else:
        order = np.argsort(key, kind="stable")
    return order, key[order]


class GroupedProducts:
    """Adds ``scale * sum_p X[ia[p]] Y[ib[p]]^T`` into a dense matrix, the pair p's
    block landing at rows ``ra[ia[p]]`` x cols ``cb[ib[p]]``.  The pairs are sorted
    by their target once; then every target block is ONE matrix product of the
    gathered blocks side by side, ``[X_a1 X_a2 ...] [Y_b1 Y_b2 ...]^T`` (the sum over
    the pairs happens inside BLAS), and the blocks are added with one fancy-index
    add per chunk of pairs.  ``ra (nA, Lr)``, ``cb (nB, Lc)``: the rows of the items
    a and the columns of the items b in an ``n1 x n1`` matrix (the last index a
    sink for padded columns); a block's target is named by its first row and
    column."""

    def __init__(self, ia, ib, ra, cb, n1, chunk=PAIR_CHUNK):
        P = int(len(ia))
        self.P = P
        self.n_a = len(ra)
        # the pairs sorted by their block's first row and column, in ranks among those there are
        ka, na = dense_rank(ra[:, 0], n1)
        kb, nb = dense_rank(cb[:, 0], n1)
        if P:
            order, key = pair_order(ka[ia], kb[ib], na, nb)
        else:
            order, key = np.zeros(0, np.int64), np.zeros(0, np.int64)
        ia, ib = ia[order], ib[order]
        starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]]) if P else np.zeros(0, np.int64)
        self.starts = starts
        self.ends = np.r_[starts[1:], P].astype(np.int64)
        self.flat = (ra[ia[starts]][:, :, None].astype(np.int64) * n1 + cb[ib[starts]][:, None, :])
        self.ia, self.ib = ia, ib
        self.gk = ra[ia[starts], 0]  # the first row of every group's block (the key of its targets)
        self.ra = ra
        self.Lr, self.Lc = ra.shape[1], cb.shape[1]
        self.chunk = chunk
        self.chunks = self._chunks(chunk)
        self._rows = None

    def _chunks(self, chunk, cuts=None):
        """Chunks of whole groups with at most ``chunk`` pairs (or one larger group),
        ending at one of the group positions ``cuts`` (sorted, from 0) when given and
        one is in reach: (first group, end group,
        first pair, end pair, the groups' (start, end) in the chunk)."""
        starts, ends = self.starts, self.ends
        out = []
        g = 0
        while g < len(starts):
            p0 = starts[g]
            g1 = max(g + 1, int(np.searchsorted(ends, p0 + chunk, side="right")))
            if cuts is not None:  # end at the last cut within, if there is one
                c = cuts[np.searchsorted(cuts, g1, side="right") - 1]
                if c > g:
                    g1 = int(c)
            out.append((g, g1, int(p0), int(ends[g1 - 1]),
                        list(zip((starts[g:g1] - p0).tolist(), (ends[g:g1] - p0).tolist()))))
            g = g1
        return out

    def add(self, T, XT, YT, scale=1.0):
        """XT (nX, k, Lr), YT (nY, k, Lc): the blocks X and Y transposed, C-contiguous.
        A pair's blocks are then contiguous rows, gathered with one ``take`` along
        the first axis, and a group's gathered ``(m, k, Lr)`` is a (m k, Lr) matrix
        whose transpose times the (m k, Lc) of Y is the group's sum (no copy:
        BLAS reads the transposed operand in place)."""
        Tf = T.reshape(-1)
        Lr, Lc = self.Lr, self.Lc
        for g0, g1, p0, p1, se in self.chunks:
            Xs = np.take(XT, self.ia[p0:p1], axis=0)
            Ys = np.take(YT, self.ib[p0:p1], axis=0)
            out = np.empty((g1 - g0, Lr, Lc))
            mm = np.dot  # (BLAS as matmul, with less dispatch: 10 % faster on these small products)
            for g, (s, e) in enumerate(se):
                mm(Xs[s:e].reshape(-1, Lr).T, Ys[s:e].reshape(-1, Lc), out=out[g])
            if scale != 1.0:
                out *= scale
            Tf[self.flat[g0:g1].ravel()] += out.ravel()

    def _row_plan(self):
        """For :meth:`row_sums` (built on first use): the items a in the order of their
        key (stable), so that the items of one key are a contiguous range, and small
        chunks of whole keys where a key's pairs allow (the temporaries stay in the
        cache), each with the sparse summation of its pairs into its range of items
        (laid out directly from the pairs ordered by item with a 16-bit radix sort:
        scipy's construction from coordinates costs 6x more)."""
        import scipy.sparse as sp  # large networks only (the pair-by-pair elimination)

        key = self.ra[:, 0]
        order = np.argsort(key.astype(np.uint16) if self.n_a and key.max() < RADIX_MAX else key, kind="stable")
        rank = np.empty(self.n_a, np.int64)
        rank[order] = np.arange(self.n_a)
        ks = key[order]
        rows = rank[self.ia]
        gk = self.gk  # the key of every group (ascending); the groups where a key begins
        cuts = np.r_[np.flatnonzero(np.r_[True, gk[1:] != gk[:-1]]), len(gk)]
        plan = []
        for g0, g1, p0, p1, se in self._chunks(self.chunk, cuts):
            t0, t1 = int(np.searchsorted(ks, gk[g0])), int(np.searchsorted(ks, gk[g1 - 1], side="right"))
            loc = rows[p0:p1] - t0  # the chunk's items: a range of the key order
            perm = np.argsort(loc.astype(np.uint16) if t1 - t0 <= RADIX_MAX else loc, kind="stable")
            ptr = np.r_[0, np.cumsum(np.bincount(loc, minlength=t1 - t0))]
            summ = sp.csr_matrix((np.ones(p1 - p0), perm.astype(np.int32), ptr.astype(np.int32)),
                                 shape=(t1 - t0, p1 - p0))
            plan.append((g0, g1, p0, p1, se, t0, t1, summ))
        return rank, plan

    def row_sums(self, Q: np.ndarray, YT: np.ndarray, n_out: int) -> np.ndarray:
        """For every pair p: ``(Q[rows_p, cols_p] Y_b)^T`` (k x Lr, b = ib[p]),
        summed into ``ia[p]``: an (n_out, k, Lr) array (n_out the number of items
        a).  ``YT`` (nY, k, Lc): the blocks Y transposed.  Q's block is fetched once
        per group and applied to all the group's Y blocks with one product; the
        sums over the pairs of an item are one sparse summation per chunk, added to
        the chunk's items, a contiguous range in key order (put in item order at
        the end)."""
        k = YT.shape[1]
        Lr, Lc = self.Lr, self.Lc
        if not self.P:
            return np.zeros((n_out, k, Lr))
        if self._rows is None:
            self._rows = self._row_plan()
        rank, plan = self._rows
        out = np.zeros((self.n_a, k * Lr))
        Qf = Q.reshape(-1)
        for g0, g1, p0, p1, se, t0, t1, summ in plan:
            Ys = np.take(YT, self.ib[p0:p1], axis=0)  # (m, k, Lc)
            Qb = Qf[self.flat[g0:g1].reshape(g1 - g0, -1)].reshape(g1 - g0, Lr, Lc)
            Z = np.empty((p1 - p0, k, Lr))
            for g, (s, e) in enumerate(se):
                np.dot(Ys[s:e].reshape(-1, Lc), Qb[g].T, out=Z[s:e].reshape(-1, Lr))
            out[t0:t1] += summ @ Z.reshape(p1 - p0, -1)
        return np.take(out, rank, 0).reshape(n_out, k, Lr)


class SegmentSum:
    """Sums the rows of an (n, m) array by contiguous groups (``group`` sorted,
    every group present): ``S @ X`` is (n_groups, m).  numpy's reduceat for few
    rows, a sparse summation matrix (scipy, much faster on many small groups)
    for many; both add the rows of a group in order."""

    def __init__(self, group: np.ndarray, n_groups: int):
        group = np.asarray(group)
        n = len(group)
        self.shape = (int(n_groups), n)
        self._starts = np.flatnonzero(np.r_[True, group[1:] != group[:-1]]) if n else np.zeros(0, int)
        contiguous = n == 0 or (np.all(np.diff(group) >= 0) and len(self._starts) == n_groups
                                and group[0] == 0)
        self._csr = None
        if n > SPARSE_SEGMENTS_ABOVE or not contiguous:
            import scipy.sparse as sp
            self._csr = sp.csr_matrix((np.ones(n), (group, np.arange(n))), shape=self.shape)

    def __matmul__(self, X: np.ndarray) -> np.ndarray:
        if self._csr is not None:
            return self._csr @ X
        if not self.shape[1]:
            return np.zeros((self.shape[0],) + X.shape[1:])
        return np.add.reduceat(X, self._starts, axis=0)


def segment_sum_matrix(group, n_groups) -> SegmentSum:
    """The summation of rows by group (:class:`SegmentSum`): ``M @ X`` sums X (n, ...) by group."""
    return SegmentSum(group, n_groups)


def seg_sum(M, X):
    """Sum of the rows of X (n, a, b...) by the groups of summation matrix M (numpy's
    reduceat takes X in any layout: a strided X is not copied to rows first)."""
    if isinstance(M, SegmentSum) and M._csr is None:
        return M @ X
    return (M @ X.reshape(X.shape[0], -1)).reshape((M.shape[0],) + X.shape[1:])


def _pairs_within(seg_start, seg_len, upper=True):
    """All index pairs (a, b), a <= b (or all ordered pairs when not ``upper``)
    of items in the same segment; items of a segment are contiguous."""
    n = int(seg_start[-1] + seg_len[-1]) if len(seg_start) else 0
    seg_of = np.repeat(np.arange(len(seg_start)), seg_len)
    pos = np.arange(n) - seg_start[seg_of]
    A, B = [], []
    maxlen = int(seg_len.max(initial=0))
    for d in range(0, maxlen):
        ok = np.flatnonzero(pos + d < seg_len[seg_of])
        A.append(ok)
        B.append(ok + d)
        if not upper and d > 0:
            A.append(ok + d)
            B.append(ok)
    if not A:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(A), np.concatenate(B)


class Structure:
    """The fixed sparsity structure of one adjustment.

    photo_col (m,): first reduced column of each photo (-1 when not adjusted)
    cam_cols (ncam, K): reduced columns of each camera's estimated parameters,
        padded with the sink column; cam_sel (ncam, K) the parameter indices.
    rpt_col (npts,): first reduced column of each reduced point (-1 otherwise)
    mk_photo, mk_point, mk_cam: per mark (structure order); n_e marks of
        eliminated points first, sorted by point, camera, photo.
    """

    def __init__(self, n_red, photo_col, cam_cols, cam_sel, rpt_col, mk_photo, mk_point, mk_cam, n_e):
        self.n_red = int(n_red)
        self.n1 = self.n_red + 1
        sink = self.n_red
        self.photo_col, self.cam_cols, self.cam_sel, self.rpt_col = photo_col, cam_cols, cam_sel, rpt_col
        self.K = cam_cols.shape[1]
        self.mk_photo, self.mk_point, self.mk_cam, self.n_e = mk_photo, mk_point, mk_cam, int(n_e)
        n = len(mk_photo)
        ne = self.n_e
        six = np.arange(6)
        self.pidx = photo_col[mk_photo][:, None] + six  # (n, 6)
        self.cidx = cam_cols[mk_cam]  # (n, K)
        self.cam_valid = self.cidx != sink
        # eliminated points: segments of marks
        pe = mk_point[:ne]
        brk = np.flatnonzero(np.r_[True, pe[1:] != pe[:-1]]) if ne else np.zeros(0, int)
        self.seg_start = brk
        self.seg_len = np.diff(np.r_[brk, ne]).astype(np.int64)
        self.e_points = pe[brk] if ne else np.zeros(0, int)  # global point index of each local point
        self.mk_lp = np.repeat(np.arange(len(brk)), self.seg_len)  # local point of each elim mark
        self.sum_pt = segment_sum_matrix(self.mk_lp, len(brk))
        # camera units: (point, camera) runs within the eliminated marks
        ce = mk_cam[:ne]
        ubrk = np.flatnonzero(np.r_[True, (pe[1:] != pe[:-1]) | (ce[1:] != ce[:-1])]) if ne else np.zeros(0, int)
        self.unit_len = np.diff(np.r_[ubrk, ne]).astype(np.int64)
        self.unit_start = ubrk  # the first mark of each unit
        self.unit_lp = self.mk_lp[ubrk] if ne else np.zeros(0, int)
        self.unit_cam = ce[ubrk] if ne else np.zeros(0, int)
        self.mk_unit = np.repeat(np.arange(len(ubrk)), self.unit_len)
        self.sum_unit = segment_sum_matrix(self.mk_unit, len(ubrk))
        self.units_are_points = len(ubrk) == len(brk)  # every point observed by one camera only
        pu = np.flatnonzero(np.r_[True, self.unit_lp[1:] != self.unit_lp[:-1]]) if len(ubrk) else np.zeros(0, int)
        self.pu_start = pu
        self.pu_len = np.diff(np.r_[pu, len(ubrk)]).astype(np.int64)
        self.sum_pu = segment_sum_matrix(self.unit_lp, len(brk))
        uidx = cam_cols[self.unit_cam]  # (nu, K)
        self.uidx = uidx
        # reduced points: marks after n_e
        self.rp_marks = np.arange(ne, n)
        self.ridx = rpt_col[mk_point[ne:]][:, None] + np.arange(3) if n > ne else np.zeros((0, 3), int)
        n1 = self.n1
        # direct (J^T J of the reduced unknowns): marks grouped by photo (one camera per photo)
        self.by_photo = np.argsort(mk_photo, kind="stable")
        sp_ = mk_photo[self.by_photo]
        b = np.flatnonzero(np.r_[True, sp_[1:] != sp_[:-1]]) if n else np.zeros(0, int)
        e = np.r_[b[1:], n]
        self.photo_runs = [(int(i0), int(i1), np.r_[self.pidx[self.by_photo[i0]], self.cidx[self.by_photo[i0]]])
                           for i0, i1 in zip(b, e)]
        # flat targets of the photos' Gram matrices (photo and camera columns), for one bincount
        self.photo_gram_flat = (np.array([r[2] for r in self.photo_runs], np.int64).reshape(len(b), -1, 1) * n1
                                + np.array([r[2] for r in self.photo_runs], np.int64).reshape(len(b), 1, -1)).ravel()
        rp = self.rp_marks
        self.s_AB = Scatter(self.pidx[rp], self.ridx, n1)
        self.s_CB = Scatter(self.cidx[rp], self.ridx, n1)
        self.s_BB = Scatter(self.ridx, self.ridx, n1)
        # Schur pairs
        a, b = _pairs_within(self.seg_start, self.seg_len)
        eq = a == b
        self.pp_eq = a[eq]
        self.pp_a, self.pp_b = a[~eq], b[~eq]
        # photo unit (mark) x camera unit of the same point
        cnt = self.pu_len[self.mk_lp] if ne else np.zeros(0, int)
        A, U = [], []
        for t in range(int(self.pu_len.max(initial=0))):
            ok = np.flatnonzero(cnt > t)
            A.append(ok)
            U.append(self.pu_start[self.mk_lp[ok]] + t)
        self.pc_a = np.concatenate(A) if A else np.zeros(0, int)
        self.pc_u = np.concatenate(U) if U else np.zeros(0, int)
        ua, ub = _pairs_within(self.pu_start, self.pu_len)
        eq = ua == ub
        self.cc_eq = ua[eq]
        self.cc_a, self.cc_b = ua[~eq], ub[~eq]
        # the elimination either as one dense product W Y^T (few reduced unknowns: BLAS
        # does n1^2 x 3 n_points flops faster than numpy does the pairs) or pair by pair
        npts = len(brk)
        n_pairs = len(self.pp_eq) + len(self.pp_a) + len(self.pc_a) + len(self.cc_a) + len(self.cc_eq)
        self.dense_schur = (npts > 0 and n1 * 3 * npts <= DENSE_MAX_ELEMS
                            and n1 * n1 * 3.0 * npts <= DENSE_FLOP_RATIO * 108.0 * n_pairs)
        if self.dense_schur:
            three = np.arange(3)
            m3 = 3 * npts
            self.z_flat_p = (self.pidx[:ne][:, :, None] * m3 + 3 * self.mk_lp[:, None, None] + three).ravel()
            self.z_flat_c = (uidx[:, :, None] * m3 + 3 * self.unit_lp[:, None, None] + three).ravel()
        self._pair_scatters = None
        self._qy_products = None
        self._photo_order = None
        self._unit_cols = None

    def row_sums_by_unit(self, Je: np.ndarray) -> np.ndarray:
        """The photo and camera rows (6+K, n) of every mark's products (the
        Jacobian's row layout, Problem._unknown_rows) summed into the reduced
        columns (n1,): one bincount per row over the marks' photos (a few bins,
        in cache; one bincount of every element into the columns is 2x slower, one
        over the marks' cameras a chain of adds into one bin), the camera rows'
        photo sums then summed by camera (a photo has one camera)."""
        if self._unit_cols is None:
            m = len(self.photo_col)
            ph = np.flatnonzero(np.bincount(self.mk_photo, minlength=m) > 0)
            cam_of = np.zeros(m, np.int64)
            cam_of[self.mk_photo] = self.mk_cam
            # the camera columns of each photo's camera rows (unused slots: the sink column)
            self._unit_cols = (ph, self.photo_col[ph][:, None] + np.arange(6), self.cam_cols[cam_of[ph]], m)
        ph, pcols, ccols, m = self._unit_cols
        sums = np.stack([np.bincount(self.mk_photo, row, minlength=m) for row in Je])[:, ph]  # (6+K, photos)
        out = np.zeros(self.n1)
        out[pcols] = sums[:6].T
        out += np.bincount(ccols.ravel(), sums[6:].T.ravel(), minlength=self.n1)
        return out

    def photo_order(self):
        """The eliminated marks in photo order (stable), the runs of each photo in it
        (start, end, the photo's 6 columns) and the summation by point of rows in
        that order (built on first use): the back substitution of many right-hand
        sides then multiplies contiguous slices, with no gather or scatter per photo."""
        if self._photo_order is None:
            ne = self.n_e
            order = self.by_photo[self.by_photo < ne]
            ph = self.mk_photo[order]
            b = np.flatnonzero(np.r_[True, ph[1:] != ph[:-1]]) if ne else np.zeros(0, int)
            e = np.r_[b[1:], ne]
            runs = [(int(i0), int(i1), self.pidx[order[i0]]) for i0, i1 in zip(b, e)]
            self._photo_order = (order, runs, segment_sum_matrix(self.mk_lp[order], len(self.seg_start)))
        return self._photo_order

    def pair_scatters(self):
        """The Scatters of the pair-by-pair elimination (built on first use)."""
        if self._pair_scatters is None:
            n1, uidx = self.n1, self.uidx
            G, pidx = GroupedProducts, self.pidx
            pe = pidx[: self.n_e]
            self._pair_scatters = (G(self.pp_eq, self.pp_eq, pe, pe, n1),
                                   G(self.pp_a, self.pp_b, pe, pe, n1),
                                   G(self.pc_a, self.pc_u, pe, uidx, n1),
                                   G(self.cc_eq, self.cc_eq, uidx, uidx, n1),
                                   G(self.cc_a, self.cc_b, uidx, uidx, n1))
        return self._pair_scatters

    def qy_products(self):
        """GroupedProducts for the rows of Q Y_j (built on first use): every ordered
        pair of units of a point, the block of Q at the first's columns x the
        second's; the first a mark (its photo columns) or a camera unit (its camera
        columns), the second a mark or a camera unit: (mark, mark), (mark, camera
        unit), (camera unit, mark), (camera unit, camera unit)."""
        if self._qy_products is None:
            G, n1, ne = GroupedProducts, self.n1, self.n_e
            pe, u = self.pidx[:ne], self.uidx
            a = np.concatenate([self.pp_eq, self.pp_a, self.pp_b])
            b = np.concatenate([self.pp_eq, self.pp_b, self.pp_a])
            ua = np.concatenate([self.cc_eq, self.cc_a, self.cc_b])
            ub = np.concatenate([self.cc_eq, self.cc_b, self.cc_a])
            self._qy_products = (G(a, b, pe, pe, n1),
                                 G(self.pc_a, self.pc_u, pe, u, n1),
                                 G(self.pc_u, self.pc_a, u, pe, n1),
                                 G(ua, ub, u, u, n1))
        return self._qy_products

    def dense_points(self, Xp, Xc):
        """The dense (n1, 3 n_points) matrix whose column block j holds the mark
        blocks Xp (n_e, 6, 3) at their photo rows and the unit blocks Xc (nu, K, 3)
        at their camera rows (duplicates summed)."""
        m3 = 3 * self.n_e_points
        out = np.bincount(self.z_flat_p, Xp.reshape(-1), minlength=self.n1 * m3)
        if len(self.z_flat_c):
            out += np.bincount(self.z_flat_c, Xc.reshape(-1), minlength=self.n1 * m3)
        return out.reshape(self.n1, m3)

    @property
    def n_e_points(self):
        return len(self.seg_start)


def inverse_spd3(U: np.ndarray) -> np.ndarray:
    """Inverses of symmetric positive definite 3x3 blocks U (n, 3, 3), from their
    upper triangles: the Cholesky factor U = L L^T written out, its triangular
    inverse M = L^-1, and U^-1 = M^T M (exactly symmetric); backward stable like
    LAPACK's, in a few dozen vector operations instead of an LU per block (~20x
    faster on 10^4 points).  Blocks that are not positive definite by these
    numbers (a pivot not above zero) fall back to ``np.linalg.inv`` for all (its
    behaviour, its LinAlgError for a singular one)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        l00 = np.sqrt(U[:, 0, 0])
        l10, l20 = U[:, 0, 1] / l00, U[:, 0, 2] / l00
        l11 = np.sqrt(U[:, 1, 1] - l10 * l10)
        l21 = (U[:, 1, 2] - l20 * l10) / l11
        l22 = np.sqrt(U[:, 2, 2] - l20 * l20 - l21 * l21)
        ok = bool(np.all(l00 > 0) and np.all(l11 > 0) and np.all(l22 > 0) and np.all(np.isfinite(l21))
                  and np.all(np.isfinite(l22)))
    if not ok:
        return np.linalg.inv(U)
    m00, m11, m22 = 1.0 / l00, 1.0 / l11, 1.0 / l22
    m10 = -l10 * m00 * m11
    m21 = -l21 * m11 * m22
    m20 = -(l20 * m00 + l21 * m10) * m22
    out = np.empty((len(l00), 3, 3))
    out[:, 0, 0] = m00 * m00 + m10 * m10 + m20 * m20
    out[:, 1, 1] = m11 * m11 + m21 * m21
    out[:, 2, 2] = m22 * m22
    out[:, 0, 1] = out[:, 1, 0] = m10 * m11 + m20 * m21
    out[:, 0, 2] = out[:, 2, 0] = m20 * m22
    out[:, 1, 2] = out[:, 2, 1] = m21 * m22
    return out


def _tdot(X, Y):
    """X^T Y for stacks: (n,k,i),(n,k,j) -> (n,i,j)."""
    return np.matmul(X.transpose(0, 2, 1), Y)


def _tvec(X, y):
    """X^T y for stacks: (n,k,i),(n,k) -> (n,i) (einsum: ~1.5-2x faster than matmul's
    stacked matrix-vector products)."""
    return np.einsum("nki,nk->ni", X, y)


def _mvec(X, y):
    """X y for stacks: (n,i,k),(n,k) -> (n,i) (einsum, as :func:`_tvec`)."""
    return np.einsum("nik,nk->ni", X, y)


class Reduced(NamedTuple):
    """The reduced normal equations ``S d_red = g`` of one damping, with what the
    back substitution and the precision need: the inverse point blocks Uinv
    (n_points, 3, 3) and Y = W U^-1 of the marks' photo blocks Yp (n_e, 6, 3) and
    of the camera units Yc (n_units, K, 3)."""

    S: np.ndarray
    g: np.ndarray
    Uinv: np.ndarray
    Yp: np.ndarray
    Yc: np.ndarray


class Linearisation:
    """The products of one linearisation (Jacobians fixed), from which the
    reduced system is formed for any damping."""

    def __init__(self, st: Structure, e, A, C, B, pt_prior_w=None, pt_prior_g=None, pt_fixed=None, ACB=None):
        """``ACB``: A, C and B side by side in one (n, 2, 6+K+3) array whose views A,
        C and B are (then every per-mark product is one batched product)."""
        self.st = st
        ne = st.n_e
        n1 = st.n1
        self.e = e
        self.A, self.B, self.C = A, B, C  # the weighted Jacobians (photo, point, camera)
        if ACB is None:
            ACB = np.concatenate([A, C, B], axis=2)
        L = A.shape[2] + C.shape[2]  # photo and camera columns
        # direct part
        T = np.zeros((n1, n1))
        # photo by photo: [A C]^T [A C] of its marks with one BLAS product (photo and camera blocks)
        # (the whole rows gathered: ``take`` would first copy a column slice to a contiguous array)
        Jr = np.take(ACB, st.by_photo, 0).reshape(-1, ACB.shape[2])[:, :L]
        if st.photo_runs:
            grams = np.stack([Jr[2 * i0:2 * i1].T @ Jr[2 * i0:2 * i1] for i0, i1, _ in st.photo_runs])
            np.add.at(T.reshape(-1), st.photo_gram_flat, 0.5 * grams.reshape(-1))
        del Jr  # (a copy of every row: not alive beside the point products)
        rp = st.rp_marks
        if len(rp):
            Ar, Cr, Br = A[rp], C[rp], B[rp]
            AB, CB, BB = _tdot(Ar, Br), _tdot(Cr, Br), _tdot(Br, Br)
            st.s_AB.add(T, lambda it: AB[it])
            st.s_CB.add(T, lambda it: CB[it])
            st.s_BB.add(T, lambda it: BB[it], 0.5)
        self.T_direct = T
        self.V_diag = 2.0 * np.diag(T)[: st.n_red].copy()
        self.ACB = ACB
        self._pt_fixed = pt_fixed if pt_fixed is not None and pt_fixed.any() else None
        self.g_red, gp = self.gradient(e, pt_prior_g)
        # point part: [A C B]^T B of the eliminated marks in one batched product
        na = A.shape[2]
        # (W^T: the layout of the pair products and the back substitution; Wp, Wc are its views)
        if ne:
            BJ = _tdot(B[:ne], ACB[:ne])  # (ne, 3, 6+K+3)
            self.WpT = np.ascontiguousarray(BJ[:, :, :na])  # (ne, 3, 6)
            if st.units_are_points:  # one camera per point: the camera units' and the points' sums are one
                UW = seg_sum(st.sum_pt, BJ[:, :, na:])
                self.WcT = np.ascontiguousarray(UW[:, :, :L - na])  # camera units (nu, 3, K)
                U = np.ascontiguousarray(UW[:, :, L - na:])
            else:
                U = seg_sum(st.sum_pt, BJ[:, :, L:])
                self.WcT = seg_sum(st.sum_unit, BJ[:, :, na:L])  # camera units (nu, 3, K)
        else:
            U = np.zeros((0, 3, 3))
            self.WpT = np.zeros((0, 3, na))
            self.WcT = np.zeros((0, 3, st.K))
        self.Wp = self.WpT.transpose(0, 2, 1)  # (ne, 6, 3)
        self.Wc = self.WcT.transpose(0, 2, 1)  # (nu, K, 3)
        di = np.arange(3)
        if pt_prior_w is not None:
            U[:, di, di] += pt_prior_w
        if self._pt_fixed is not None:
            U[:, di, di] += self._pt_fixed
        self.U, self.g_pt = U, gp
        self.U_diag = U[:, di, di].copy()
        self._Wd = None  # dense W of the dense elimination (built on first use)

    def gradient(self, e: np.ndarray, pt_prior_g: Optional[np.ndarray] = None, ACB: Optional[np.ndarray] = None):
        """``-J^T e`` of the weighted residuals ``e`` (n, 2) and Jacobians ``ACB``
        (default this linearisation's; those of a later state for a chord step): the
        reduced unknowns' part (n1,) and the eliminated points' (n_points, 3), point
        priors' gradient ``pt_prior_g`` added, fixed coordinates zero."""
        st = self.st
        ACB = self.ACB if ACB is None else ACB
        n1 = st.n1
        na, L = self.A.shape[2], self.A.shape[2] + self.C.shape[2]
        Je = -_tvec(ACB, e)  # every mark's J^T e at once: photo, camera and point parts (n, 6+K+3)
        rhs = np.bincount(st.pidx.ravel(), Je[:, :na].ravel(), minlength=n1)
        rhs += np.bincount(st.cidx.ravel(), Je[:, na:L].ravel(), minlength=n1)
        rp = st.rp_marks
        if len(rp):
            rhs += np.bincount(st.ridx.ravel(), Je[rp, L:].ravel(), minlength=n1)
        gp = seg_sum(st.sum_pt, Je[: st.n_e, L:]) if st.n_e else np.zeros((0, 3))
        return rhs, self._point_gradient(gp, pt_prior_g)

    def _point_gradient(self, gp: np.ndarray, pt_prior_g: Optional[np.ndarray]) -> np.ndarray:
        """The eliminated points' gradient ``gp`` (n_points, 3) with the point priors'
        added and the fixed coordinates' zero (in place)."""
        if pt_prior_g is not None:
            gp += pt_prior_g
        if self._pt_fixed is not None:
            gp[self._pt_fixed] = 0.0
        return gp

    def gradient_rows(self, J: np.ndarray, we: np.ndarray, pt_prior_g: Optional[np.ndarray] = None):
        """:meth:`gradient` from the unweighted Jacobian rows ``J`` (2, 6+K+3, n) of a
        state (Problem._unknown_rows' layout) and its weighted residuals times their
        weights ``we`` (n, 2): J^T (w e) is (w J)^T e, so the weighted rows are not
        formed in the marks' layout (a chord or deletion step needs only the gradient)."""
        st = self.st
        n1, ne = st.n1, st.n_e
        L = self.A.shape[2] + self.C.shape[2]
        nwe = -we.T  # (2, n), contiguous
        Je = J[0] * nwe[0]  # (6+K+3, n): every mark's -J^T e, one contiguous row per unknown
        Je += J[1] * nwe[1]
        rhs = st.row_sums_by_unit(Je[:L])
        rp = st.rp_marks
        if len(rp):
            rhs += np.bincount(st.ridx.T.ravel(), Je[L:, rp].ravel(), minlength=n1)
        gp = seg_sum(st.sum_pt, np.ascontiguousarray(Je[L:, :ne].T)) if ne else np.zeros((0, 3))
        return rhs, self._point_gradient(gp, pt_prior_g)

    def reduced_rhs(self, g_red: np.ndarray, g_pt: np.ndarray, Yp: np.ndarray, Yc: np.ndarray) -> np.ndarray:
        """``g_red - W U^-1 g_pt`` (n1,) with Y = W U^-1 of some damping."""
        st = self.st
        g = g_red.copy()
        if len(g_pt):
            g -= np.bincount(st.pidx[: st.n_e].ravel(), _mvec(Yp, np.take(g_pt, st.mk_lp, 0)).ravel(), minlength=st.n1)
            g -= np.bincount(st.uidx.ravel(), _mvec(Yc, np.take(g_pt, st.unit_lp, 0)).ravel(), minlength=st.n1)
        return g

    # -- the reduced system for a damping lam ---------------------------------------
    def reduce(self, lam: float = 0.0, extra_S: Optional[np.ndarray] = None,
               extra_g: Optional[np.ndarray] = None) -> "Reduced":
        """The reduced system for damping ``lam`` (Marquardt: ``lam`` times the
        diagonal, floored at DAMPING_DIAG_FLOOR), ``extra_S``/``extra_g`` added
        (priors and scale bars on the reduced unknowns)."""
        st = self.st
        di = np.arange(3)
        U = self.U
        if lam > 0:
            U = U.copy()
            U[:, di, di] += lam * np.maximum(self.U_diag, DAMPING_DIAG_FLOOR)
        Uinv = inverse_spd3(U) if len(U) else U
        # Y = W U^-1, formed transposed (Y^T = U^-T W^T: the layout of W^T), Yp and Yc its views
        if len(U):
            UinvT = np.ascontiguousarray(Uinv.transpose(0, 2, 1))  # (matmul is 2x slower on a transposed view)
            YpT = np.matmul(np.take(UinvT, st.mk_lp, 0), self.WpT)
            YcT = np.matmul(np.take(UinvT, st.unit_lp, 0), self.WcT)
        else:
            YpT, YcT = self.WpT, self.WcT
        Yp, Yc = YpT.transpose(0, 2, 1), YcT.transpose(0, 2, 1)
        T = self.T_direct.copy()
        if st.dense_schur and len(U):
            if self._Wd is None:
                self._Wd = st.dense_points(self.Wp, self.Wc)
            Yd = st.dense_points(Yp, Yc)
            T -= 0.5 * (self._Wd @ Yd.T)
        elif len(U):
            s_ppeq, s_pplt, s_pc, s_cceq, s_cclt = st.pair_scatters()
            WpT, WcT = self.WpT, self.WcT
            s_ppeq.add(T, YpT, WpT, -0.5)
            s_pplt.add(T, YpT, WpT, -1.0)
            s_pc.add(T, YpT, WcT, -1.0)
            s_cceq.add(T, YcT, WcT, -0.5)
            s_cclt.add(T, YcT, WcT, -1.0)
        n = st.n_red
        S = symmetrise_in_place(T, n)
        g = self.reduced_rhs(self.g_red, self.g_pt, Yp, Yc)[:n]
        if extra_S is not None:
            S += extra_S
        if extra_g is not None:
            g += extra_g
        if lam > 0:
            vd = self.V_diag if extra_S is None else self.V_diag + np.diag(extra_S)
            S[np.diag_indices(n)] += lam * np.maximum(vd, DAMPING_DIAG_FLOOR)
        return Reduced(S, g, Uinv, Yp, Yc)

    def back_substitute(self, d_red, Uinv, g_pt=None):
        """Point increments (n_e_points, 3) from the reduced increments
        (``g_pt``: the points' right-hand side, default the linearisation's); with
        several right-hand sides, ``d_red`` (n_red, k) and ``g_pt`` (n_e_points, 3, k)
        give (n_e_points, 3, k)."""
        st = self.st
        many = d_red.ndim == 2
        if not len(Uinv):
            return np.zeros((0, 3) + d_red.shape[1:])
        g_pt = self.g_pt if g_pt is None else g_pt
        dr = np.concatenate([d_red, np.zeros((1,) + d_red.shape[1:])])
        if many:  # photo by photo and camera by camera: one BLAS product each
            k = d_red.shape[1]
            ne = st.n_e
            order, runs, sum_pt = st.photo_order()
            W = np.take(self.WpT, order, 0).reshape(-1, 6)  # (3 ne, 6), the marks in photo order
            t = np.empty((3 * ne, k))
            for i0, i1, cols in runs:
                np.matmul(W[3 * i0:3 * i1], dr[cols], out=t[3 * i0:3 * i1])
            del W
            s = seg_sum(sum_pt, t.reshape(ne, 3, k))
            tu = np.empty((len(st.unit_cam), 3, k))
            for q in np.unique(st.unit_cam):
                u = np.flatnonzero(st.unit_cam == q)
                tu[u] = (self.WcT[u].reshape(-1, st.K) @ dr[st.cam_cols[q]]).reshape(-1, 3, k)
            s += seg_sum(st.sum_pu, tu)
            return np.matmul(Uinv, g_pt - s)
        t = _mvec(self.WpT, dr[st.pidx[: st.n_e]])
        s = seg_sum(st.sum_pt, t)
        tu = _mvec(self.WcT, dr[st.uidx])
        s += seg_sum(st.sum_pu, tu)
        return _mvec(Uinv, g_pt - s)


def symmetric_from_upper(X, block=UPPER_BLOCK):
    """X with its strict lower triangle replaced by the upper one's transpose
    (in place, by cache-sized blocks)."""
    n = X.shape[0]
    for i in range(0, n, block):
        i1 = min(n, i + block)
        d = X[i:i1, i:i1]
        d[...] = np.triu(d) + np.triu(d, 1).T
        for j in range(i1, n, block):
            j1 = min(n, j + block)
            X[j:j1, i:i1] = X[i:i1, j:j1].T
    return X


def symmetrise_in_place(T, n, block=BLOCK):
    """T[:n, :n] + T[:n, :n]^T written over T[:n, :n] (by cache-sized blocks);
    returns that view of T."""
    for i in range(0, n, block):
        i1 = min(n, i + block)
        d = T[i:i1, i:i1]
        d += d.T.copy()
        for j in range(i1, n, block):
            j1 = min(n, j + block)
            a = T[i:i1, j:j1]
            a += T[j:j1, i:i1].T
            T[j:j1, i:i1] = a.T
    return T[:n, :n]


# -- solving the reduced system ------------------------------------------------------
class Factor:
    """Cholesky factor of a Jacobi-scaled symmetric positive definite matrix:
    numpy for small systems (no scipy import), LAPACK through scipy for larger
    ones, SuperLU for large sparse ones."""

    def __init__(self, S, sparse_above=SPARSE_ABOVE):
        n = S.shape[0]
        d = np.diag(S).copy()
        bad = ~(d > 0)
        d[bad] = 1.0
        self.scale = 1.0 / np.sqrt(d)
        Ss = S * self.scale[:, None]
        Ss *= self.scale[None, :]
        self.sparse = False
        self._Ss = None
        self._numpy = n <= NUMPY_FACTOR_MAX
        if self._numpy:  # a small system: numpy's Cholesky (the check, the pivots and the solves)
            L = np.linalg.cholesky(Ss)
            self._Ss = Ss
            self._L = L
            self._Linv = None  # L^-1, formed at the first solve
            self.min_pivot = float(np.min(np.diag(L)) ** 2) if n else 1.0
            return
        import scipy.linalg as sla
        if n > sparse_above:
            nnz = np.count_nonzero(Ss)
            if nnz < SPARSE_DENSITY * n * n:
                import scipy.sparse as sp
                import scipy.sparse.linalg as spla
                self.sparse = True
                self._Ss = Ss  # kept for a dense inverse
                A = sp.csc_matrix(Ss)
                self.lu = spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                                    options={"SymmetricMode": True})
                dU = self.lu.U.diagonal()
                if np.any(~(dU > SPARSE_PIVOT_RTOL * np.abs(dU).max(initial=1.0))):
                    raise np.linalg.LinAlgError("reduced normal matrix is not positive definite")
                self.min_pivot = float(np.min(np.abs(dU))) if n else 1.0
                return
        self.cf = sla.cho_factor(Ss, lower=False, overwrite_a=True, check_finite=False)  # Ss is ours
        dg = np.diag(self.cf[0])
        self.min_pivot = float(np.min(dg) ** 2) if n else 1.0

    def solve(self, b):
        bs = b * (self.scale if b.ndim == 1 else self.scale[:, None])
        if self._numpy:
            # numpy has no triangular solve: L^-1 once (the cost of one LU), then every solve
            # (a step, its chord steps, the columns of the blunder detection) two products
            if self._Linv is None:
                self._Linv = np.linalg.inv(self._L) if len(bs) else self._L
            x = self._Linv.T @ (self._Linv @ bs) if len(bs) else bs
        elif self.sparse:
            x = self.lu.solve(bs)
        else:
            import scipy.linalg as sla
            x = sla.cho_solve(self.cf, bs, check_finite=False)
        return x * (self.scale if b.ndim == 1 else self.scale[:, None])

    def inverse(self):
        """The full inverse (dense), for the covariance of the reduced unknowns:
        LAPACK's inverse from the Cholesky factor (dpotri, a third of the work of
        solving for the identity); a sparse factor is replaced by a dense one;
        a small system: numpy's inverse."""
        if self._numpy:
            X = np.linalg.inv(self._Ss) if len(self._Ss) else self._Ss.copy()
            X = 0.5 * (X + X.T)
        else:
            import scipy.linalg as sla
            cf = sla.cho_factor(self._Ss, lower=False, check_finite=False)[0] if self.sparse else self.cf[0]
            X, info = sla.lapack.dpotri(cf, lower=0, overwrite_c=False)
            if info != 0:
                raise np.linalg.LinAlgError("reduced normal matrix is not positive definite")
            X = symmetric_from_upper(X)
        X *= self.scale[:, None]
        X *= self.scale[None, :]
        return X
