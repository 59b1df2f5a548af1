"""The ring-code family and its decoder (solver.sensor.codes): the family is the
documented one, every two codes differ in at least 4 sectors in every
rotation, and no reading with up to three wrong sectors (or one unclear and
two wrong) is ever taken for another id; rendered targets under perspective
and blur read right or not at all."""
import itertools

import numpy as np
import pytest

from solver.project import Camera
from solver.sensor import camera as cm
from solver.sensor import codes, detect
from targets_support import grid, look_at_plane, match, render, true_centres

ALL = np.arange(1 << codes.BITS)


def _popcount(x):
    x = np.asarray(x, np.int64)
    return sum((x >> k) & 1 for k in range(codes.BITS))


def _rotations():
    """(ids, BITS) every rotation of every code."""
    return np.array([codes.rotations(w) for w in codes.CODEWORDS], np.int64)


def test_the_family_is_the_documented_rule():
    assert tuple(codes.family()) == codes.CODEWORDS
    assert codes.MAX_ID == len(codes.CODEWORDS) == 81


def test_every_two_codes_differ_in_four_sectors_in_every_rotation():
    rot = _rotations()
    base = np.array(codes.CODEWORDS, np.int64)
    d = _popcount(base[:, None, None] ^ rot[None, :, :]).min(axis=2)  # (ids, ids)
    np.fill_diagonal(d, codes.BITS)
    assert d.min() == codes.MIN_DISTANCE == 4
    w = _popcount(base)
    assert w.min() >= 4 and w.max() <= codes.BITS - 4  # >= 4 from an unmarked dot and from a full ring


def test_every_rotation_of_every_code_reads_as_its_id():
    rot = _rotations()
    ids = codes.decode_words(rot.ravel(), np.zeros(rot.size, np.int64)).reshape(rot.shape)
    assert np.array_equal(ids, np.repeat(np.arange(1, codes.MAX_ID + 1)[:, None], codes.BITS, 1))


def test_one_unclear_sector_is_filled_in():
    rot = _rotations().ravel()
    want = np.repeat(np.arange(1, codes.MAX_ID + 1), codes.BITS)
    for k in range(codes.BITS):
        bit = np.int64(1) << k
        for value in (0, 1):  # the unclear sector read either way
            word = (rot & ~bit) | (bit * value)
            assert np.array_equal(codes.decode_words(word, np.full(len(rot), bit)), want)


def test_no_reading_with_up_to_three_wrong_sectors_is_another_id():
    rot = _rotations().ravel()
    want = np.repeat(np.arange(1, codes.MAX_ID + 1), codes.BITS)
    none = np.zeros(len(rot), np.int64)
    masks = [sum(1 << b for b in c) for n in (1, 2, 3) for c in itertools.combinations(range(codes.BITS), n)]
    for m in masks:
        ids = codes.decode_words(rot ^ m, none)
        assert np.all((ids == 0) | (ids == want)), hex(m)  # (an arc's edge moved reads as the same code turned)
    # one unclear sector and up to two wrong clear ones
    rng = np.random.default_rng(3)
    for _ in range(400):
        u = int(rng.integers(codes.BITS))
        wrong = rng.choice([b for b in range(codes.BITS) if b != u], size=int(rng.integers(1, 3)), replace=False)
        m = sum(1 << int(b) for b in wrong)
        ids = codes.decode_words(rot ^ m ^ ((rng.integers(2) << u)), np.full(len(rot), 1 << u))
        assert np.all((ids == 0) | (ids == want))


def test_random_readings_are_rarely_codes_and_an_unmarked_dot_never():
    assert codes.decode_words(np.array([0, (1 << codes.BITS) - 1]), np.zeros(2, np.int64)).tolist() == [0, 0]
    ids = codes.decode_words(ALL, np.zeros_like(ALL))
    assert np.count_nonzero(ids) == sum(len(set(codes.rotations(w))) for w in codes.CODEWORDS)
    assert np.count_nonzero(ids) / len(ALL) < 0.02


def test_dark_sectors_draw_the_codeword():
    step = 2 * np.pi / codes.BITS
    for i in range(1, codes.MAX_ID + 1):
        word = 0
        for a0, a1 in codes.dark_sectors(i):
            for k in range(int(round(a0 / step)), int(round(a1 / step))):
                word |= 1 << (k % codes.BITS)
        assert word == codes.codeword(i)
    with pytest.raises(ValueError):
        codes.codeword(codes.MAX_ID + 1)


CAM = Camera("c", 900, 700, 0.005, cm.param_vector({"c": 16.0}))


@pytest.mark.parametrize("tilt,blur,noise", [(0, 0.0, 0.01), (40, 0.8, 0.01), (60, 1.2, 0.02)])
def test_rendered_targets_read_right_or_not_at_all(tilt, blur, noise):
    ids = np.arange(1, 31)
    T = grid(6, 5, 48.0, 4.0, code_ids=ids)
    T[::7, 3] = 0  # a few plain dots among them
    R, X0 = look_at_plane(800.0, tilt, 25, 15)
    img = render(CAM, R, X0, T, ss=4, blur_px=blur, noise=noise, rng=tilt)
    tr = true_centres(CAM, R, X0, T)
    found = detect.detect(img)
    m = match(found.xy_px, tr, 1.5)
    got = np.where(m >= 0, found.code[m], -1)
    want = T[:, 3].astype(int)
    assert np.all((got == want) | (got <= 0)), list(zip(want[got != want], got[got != want]))  # no wrong id
    # every coded target whose ring is inside the photo is read
    ring_r = codes.QUIET_RADIUS * 4.0 * 16.0 / 800.0 / 0.005  # the quiet zone's radius in px, frontal
    inner = ((tr[:, 0] > ring_r) & (tr[:, 0] < CAM.width_px - ring_r) & (tr[:, 1] > ring_r)
             & (tr[:, 1] < CAM.height_px - ring_r))
    assert np.all(got[inner & (want > 0)] == want[inner & (want > 0)])
    assert np.all(found.code_state[m[inner & (want == 0)]] != codes.DECODED)
