"""Coded targets: the ring-code family of this project and its decoder.

The target (as printed by ``python -m solver targets-sheet``; all radii in
units of the central dot's radius ``r``, the sheet's ``--diameter-mm`` being
``2 r``)::

    radius 0 .. 1      the dot: the measured point (its centre)
    radius 1 .. 2      clear (background colour)
    radius 2 .. 3.4    the code ring: 16 equal sectors of 22.5 degrees,
                       sector k from k*22.5 to (k+1)*22.5 degrees counter-clockwise
                       from the target's +x axis; bit k = 1: sector k in the
                       dot's colour, 0: background colour
    radius 3.4 .. 4.2  clear (the quiet zone; keep other marks out of it)

Printed black on white (or, for retro-reflective material, reflective on
black: the decoder reads "the dot's colour" either way).  The artwork is this
project's own; it is not any other program's target design.

The family: 16-bit words ``w`` (bit k = sector k) read up to a rotation (the
decoder does not know where sector 0 is), so a code is a rotation class.  The
ids 1, 2, ... are the classes taken by one rule, reproducible from this text:
in increasing order of ``w`` (each class by its smallest rotation), take
every class with 4 to 12 dark sectors whose every rotation differs in at least
``MIN_DISTANCE = 4`` sectors from every rotation of every class taken before.
That gives :data:`CODEWORDS`, 81 codes (``family()`` regenerates them; a test
checks it).  An unmarked dot (all sectors clear) and a full ring both differ
from every code in at least 4 sectors.

Decoding (:func:`ring_samples`, :func:`read_rings`), vectorised over targets: the ring is sampled on
ellipses (the dot's fitted ellipse scaled to radii 2.45 and 2.95, an affine
approximation of the perspective that holds for targets small against their
distance), 6 samples per sector; the sector grid is aligned by the phase that
makes the sectors most decisive; each sector's mean, between the dot's level
and the background's (measured in the clear rings at radius 1.5 and 3.8),
gives its bit and a margin.  A reading is accepted when

* both clear rings are clear (no foreign mark, the ellipse is the dot's),
* at most one sector is unclear (margin below ``MIN_MARGIN``); it is then the
  one unknown, and exactly one of its two values must give a code,
* the word is a code (a rotation of one of CODEWORDS).

Error tolerance: one unclear sector is filled in; a reading with one unclear
sector and up to two wrong clear sectors, or with up to three wrong clear
sectors, is never taken for another id (it is rejected), because codes differ
in at least 4 sectors.  A target whose ring shows marks but gives no code is
reported as unread (state ``UNREAD``), never guessed.
"""
from __future__ import annotations

import numpy as np


#: number of sectors (bits) of the code ring
BITS = 16
#: every two codes differ in at least this many sectors, in every rotation
MIN_DISTANCE = 4
#: a code has this many dark sectors at least / at most
MIN_WEIGHT, MAX_WEIGHT = 4, 12

# -- geometry, in units of the dot's radius ------------------------------------------------
DOT_RADIUS = 1.0
RING_INNER, RING_OUTER = 2.0, 3.4
QUIET_RADIUS = 4.2
#: where the decoder samples: the code band (inside the ring, clear of its edges) and the two clear rings
SAMPLE_RADII = (2.45, 2.95)
CLEAR_INNER, CLEAR_OUTER = 1.5, 3.8
SAMPLES_PER_SECTOR = 6

#: a sector's level must lie this far (fraction of dot-to-background contrast) from the middle to count as read
MIN_MARGIN = 0.2
#: a clear ring is clear when no sample of it is further than this fraction toward the dot's level
CLEAR_LIMIT = 0.35
#: a ring "shows marks" when a code-band sample is this far toward the dot's level
MARK_LEVEL = 0.5

# -- decoder states ---------------------------------------------------------------------------
NO_RING = 0  # nothing in the code band: an uncoded target
DECODED = 1
UNREAD = -1  # marks in the code band (or in the clear rings) but no code: not guessed

#: the 81 codes, ids 1..81 in this order (see the module docstring for the rule)
CODEWORDS = (
    0x000F, 0x0033, 0x0055, 0x00A5, 0x00C3, 0x00FF, 0x016D, 0x0249, 0x0303, 0x033F, 0x03CF, 0x03F3, 0x046B,
    0x049D, 0x0505, 0x051B, 0x0577, 0x05A3, 0x05C9, 0x062D, 0x0653, 0x06B7, 0x075D, 0x0889, 0x0917, 0x0959,
    0x0963, 0x09AF, 0x09B1, 0x09C5, 0x0A1D, 0x0A65, 0x0A7B, 0x0C3F, 0x0CCF, 0x0CF3, 0x0ED9, 0x0F0F, 0x0F33,
    0x0FA9, 0x0FFF, 0x111D, 0x1147, 0x117B, 0x11B7, 0x12BD, 0x12EB, 0x13E5, 0x158F, 0x16DF, 0x1717, 0x176F,
    0x1A57, 0x1A8F, 0x1B1B, 0x1CB9, 0x1D5F, 0x1DEB, 0x1EED, 0x1FD5, 0x24E7, 0x2675, 0x269B, 0x2727, 0x27ED,
    0x2AA7, 0x2ACB, 0x2AFD, 0x2B77, 0x2CD5, 0x2D2D, 0x2F5B, 0x3333, 0x33FF, 0x3535, 0x379D, 0x3CFF, 0x3F3F,
    0x5555, 0x5BDF, 0x5F77,
)
MAX_ID = len(CODEWORDS)
_MASK = (1 << BITS) - 1


def rotations(word: int) -> list:
    """The BITS rotations of a word (rotation by k: sector j becomes sector j - k)."""
    return [((word >> k) | (word << (BITS - k))) & _MASK for k in range(BITS)]


def family(bits: int = BITS, min_distance: int = MIN_DISTANCE, weights=(MIN_WEIGHT, MAX_WEIGHT)) -> list:
    """The code family by the rule of the module docstring (for ``bits`` sectors)."""
    mask = (1 << bits) - 1
    w = np.arange(1 << bits, dtype=np.int64)
    popcount = np.zeros(1 << bits, np.int64)
    for k in range(bits):
        popcount += (w >> k) & 1
    rot = np.stack([((w >> k) | (w << (bits - k))) & mask for k in range(bits)], 1)
    classes = np.flatnonzero((rot.min(1) == w) & (popcount >= weights[0]) & (popcount <= weights[1]))
    taken = np.zeros(0, np.int64)
    out = []
    for c in classes:  # in increasing order
        if len(taken) and popcount[taken ^ c].min() < min_distance:
            continue
        out.append(int(c))
        taken = np.concatenate([taken, rot[c]])
    return out


def _lookup() -> np.ndarray:
    lut = np.zeros(1 << BITS, np.int16)
    for i, w in enumerate(CODEWORDS, start=1):
        lut[rotations(w)] = i
    return lut


#: id of every 16-bit reading (0: not a code)
_LUT = _lookup()


def codeword(code_id: int) -> int:
    if not 1 <= code_id <= MAX_ID:
        raise ValueError(f"coded target id {code_id} does not exist (ids 1 to {MAX_ID})")
    return CODEWORDS[code_id - 1]


def dark_sectors(code_id: int) -> list:
    """The code ring's dark arcs of target ``code_id`` as (start, end) angles in
    radians (counter-clockwise from the target's +x axis), adjacent sectors merged."""
    w = codeword(code_id)
    on = [(w >> k) & 1 for k in range(BITS)]
    step = 2 * np.pi / BITS
    if all(on):
        return [(0.0, 2 * np.pi)]
    start = on.index(0)  # begin at a clear sector so that no arc wraps
    arcs, k = [], 0
    while k < BITS:
        j = (start + k) % BITS
        if on[j]:
            n = 1
            while k + n < BITS and on[(start + k + n) % BITS]:
                n += 1
            arcs.append((j * step, (j + n) * step))
            k += n
        else:
            k += 1
    return arcs


def decode_words(words: np.ndarray, unclear: np.ndarray) -> np.ndarray:
    """Ids (0 = none) of readings ``words`` (uint, bit k = sector k) with the
    unclear sectors given as a bit mask: no unclear sector, the word must be a
    code; one unclear sector: exactly one of its two values must give a code;
    more: no id."""
    words = np.asarray(words, np.int64) & _MASK
    unclear = np.asarray(unclear, np.int64) & _MASK
    n_unclear = np.zeros(words.shape, int)
    for k in range(BITS):
        n_unclear += (unclear >> k) & 1
    a = _LUT[words & ~unclear]
    b = _LUT[(words & ~unclear) | unclear]
    one = n_unclear == 1
    ids = np.where(n_unclear == 0, a, 0)
    ids = np.where(one & (a > 0) & (b == 0), a, ids)
    ids = np.where(one & (b > 0) & (a == 0), b, ids)
    return ids.astype(int)


def ring_points(centre: np.ndarray, affine: np.ndarray, radii, n_angles: int) -> np.ndarray:
    """Pixel positions (n, len(radii), n_angles, 2) on the ellipses ``centre + rho
    * affine @ (cos t, -sin t)``, t = 2 pi (j + 0.5) / n_angles: for an affine map
    with a positive determinant, counter-clockwise as seen on the photo (the
    pixel frame's y runs down), the printed order of the sectors."""
    t = 2 * np.pi * (np.arange(n_angles) + 0.5) / n_angles
    u = np.stack([np.cos(t), -np.sin(t)], axis=-1)  # (t, 2)
    rho = np.asarray(radii, float)
    d = np.einsum("nij,tj->nti", affine, u)  # (n, t, 2)
    return centre[:, None, None, :] + rho[None, :, None, None] * d[:, None, :, :]


def ring_samples(centre_px: np.ndarray, affine: np.ndarray):
    """Where to sample the image around dots: ``(band (n, 2, m, 2), clear (n, 2, m, 2))``,
    the code band at SAMPLE_RADII and the clear rings at CLEAR_INNER and CLEAR_OUTER,
    m = BITS * SAMPLES_PER_SECTOR angles.

    centre_px (n, 2): the dots' centres (pixel frame); affine (n, 2, 2): the
    map from the dot's unit circle to its image (the fitted ellipse:
    ``centre + affine @ (cos t, sin t)`` runs along its edge), with a positive
    determinant (a mirrored map would read the ring backwards)."""
    m = BITS * SAMPLES_PER_SECTOR
    centre_px = np.asarray(centre_px, float)
    pts = ring_points(centre_px, affine, SAMPLE_RADII + (CLEAR_INNER, CLEAR_OUTER), m)
    k = len(SAMPLE_RADII)
    return pts[:, :k], pts[:, k:]


def read_rings(band: np.ndarray, clear: np.ndarray, dot_level: np.ndarray, background_level: np.ndarray):
    """Read code rings from the grey values at the positions of :func:`ring_samples`
    (nan outside the image); dot_level, background_level (n,): grey values
    inside the dot and around it.

    Returns ``(ids (n,) int, state (n,) int, margin (n,) float)``: the id
    (0 when none), NO_RING / DECODED / UNREAD, and the smallest margin of the
    sectors read (0..0.5, fraction of the contrast)."""
    n = len(band)
    if n == 0:
        return np.zeros(0, int), np.zeros(0, int), np.zeros(0)
    contrast = np.asarray(dot_level, float) - np.asarray(background_level, float)
    contrast = np.where(np.abs(contrast) > 1e-9, contrast, 1e-9)
    # 0 = background, 1 = the dot's level
    band = (band - background_level[:, None, None]) / contrast[:, None, None]
    clear = (clear - background_level[:, None, None]) / contrast[:, None, None]
    inside_image = np.all(np.isfinite(band), axis=(1, 2)) & np.all(np.isfinite(clear), axis=(1, 2))
    profile = np.nan_to_num(band).mean(axis=1)  # (n, m)
    marks = np.nan_to_num(band).max(axis=(1, 2)) > MARK_LEVEL
    clear_ok = np.nan_to_num(clear, nan=1.0).max(axis=(1, 2)) < CLEAR_LIMIT
    # align the sector grid: of the SAMPLES_PER_SECTOR phases, the one whose sectors are most decisive
    core = slice(SAMPLES_PER_SECTOR // 4, SAMPLES_PER_SECTOR - SAMPLES_PER_SECTOR // 4)
    best_val = np.zeros((n, BITS))
    best_score = np.full(n, -np.inf)
    for s in range(SAMPLES_PER_SECTOR):
        p = np.roll(profile, -s, axis=1).reshape(n, BITS, SAMPLES_PER_SECTOR)[:, :, core].mean(axis=2)
        score = np.abs(p - 0.5).sum(axis=1)
        better = score > best_score
        best_score = np.where(better, score, best_score)
        best_val[better] = p[better]
    weights = 1 << np.arange(BITS, dtype=np.int64)
    words = ((best_val > 0.5) * weights).sum(axis=1)
    margin_k = np.abs(best_val - 0.5)
    unclear = ((margin_k < MIN_MARGIN) * weights).sum(axis=1)
    ids = np.where(inside_image & clear_ok, decode_words(words, unclear), 0)
    state = np.where(ids > 0, DECODED, np.where(marks, UNREAD, NO_RING))
    clear_margin = np.where(margin_k >= MIN_MARGIN, margin_k, np.inf).min(axis=1)
    return ids, state, np.where(ids > 0, clear_margin, 0.0)
