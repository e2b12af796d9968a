"""Random MIMO systems for comparisons with SLICOT, covering the hard cases of subspace
identification: near-equal singular values at the chosen order (sigma_(n+1) / sigma_n up to
0.999) and graded systems (sigma_n / sigma_1 down to 1e-4).

A system of order 1-5 is built in modal form (real poles and complex pairs inside the unit
circle) with input gains that fall over up to four decades (graded) and simulated with process
and output noise of 1e-3 to 1e-1 of the unit input, 3000 samples, as in the issue that asked
for this comparison. It is then identified at an order
``n`` of 2-5 (``block_rows = n + 4``), chosen so that ``sigma_(n+1) / sigma_n`` falls in a
requested band: beyond the true order both are noise-level singular values, which cluster,
so an over-specified order gives the near-equal cases.

Each try draws from its own generator, ``numpy.random.default_rng([seed, try])``, so a data set
found once is rebuilt from its ``(try, order)`` alone: :data:`PICKS` holds those of
``find_picks(SEED, 125)`` (found with SLICOT's singular values; ``python
tests/sysid/random_systems.py`` finds them again, some 36,000 SLICOT calls), and
:func:`systems_at` rebuilds the 500 data sets with 500 calls. The tests then check every band
again from SLICOT's singular values.
"""

from __future__ import annotations

import numpy as np

#: bands of sigma_(n+1) / sigma_n
RATIO_BANDS = ((0.0, 0.8), (0.8, 0.9), (0.9, 0.99), (0.99, 0.999))
ORDERS = (2, 3, 4, 5)


def _modal_poles(rng, n_modes):
    """Poles inside the unit circle: real ones and complex pairs (one entry per pair)."""
    poles, count = [], 0
    while count < n_modes:
        if rng.random() < 0.4 and count + 2 <= n_modes:
            poles.append(rng.uniform(0.5, 0.95) * np.exp(1j * rng.uniform(0.2, 2.5)))
            count += 2
        else:
            poles.append(complex(rng.uniform(-0.9, 0.95)))
            count += 1
    return poles


def random_data(rng, n_samples=3000):
    """``(u, y)`` shaped (n_samples, m), (n_samples, l) of a random graded system of order 1-5.

    Simulated in modal coordinates (the data do not depend on the state basis): a real mode
    ``x[k+1] = p x[k] + b u[k] + w[k]`` by ``lfilter``, a complex pair as one complex mode
    ``z[k+1] = p z[k] + ...`` whose real and imaginary parts are its two states.
    """
    from scipy.signal import lfilter

    m, l = int(rng.integers(1, 3)), int(rng.integers(1, 3))
    poles = _modal_poles(rng, int(rng.integers(1, 6)))
    noise = 10 ** rng.uniform(-3, -1)
    u = rng.normal(size=(n_samples, m))
    states = []
    gains = 10.0 ** (-rng.uniform(0, 4) * np.sort(rng.random(len(poles))))
    for pole, gain in zip(poles, gains):
        pair = pole.imag != 0
        drive = gain * u @ rng.normal(size=(m, 2 if pair else 1))
        drive = drive + noise * rng.normal(size=drive.shape)
        if pair:
            z = lfilter([0.0, 1.0], [1.0, -pole], drive[:, 0] + 1j * drive[:, 1])
            states += [z.real, z.imag]
        else:
            states.append(lfilter([0.0, 1.0], [1.0, -pole.real], drive[:, 0]))
    x = np.stack(states, axis=1)
    y = x @ rng.normal(size=(x.shape[1], l)) + u @ rng.normal(size=(m, l))
    return u, y + noise * rng.normal(size=y.shape)


def band_of(ratio):
    for index, (lo, hi) in enumerate(RATIO_BANDS):
        if lo <= ratio < hi:
            return index
    return None


SEED = 20261217


def _try(seed, index, singular_values, wanted):
    """Try ``index``: its data, and the first order (in a random order of :data:`ORDERS`) whose
    ``sigma_(n+1) / sigma_n`` falls in a band ``wanted(band)`` accepts."""
    rng = np.random.default_rng([seed, index])
    u, y = random_data(rng)
    for order in rng.permutation(ORDERS):
        order = int(order)
        sigma = singular_values(u, y, order, order + 4)
        band = band_of(sigma[order] / sigma[order - 1])
        if band is not None and wanted(band) and sigma[order - 1] / sigma[0] >= 1e-4:
            return band, u, y, order, sigma
    return None


def find_picks(seed, per_band, singular_values, max_tries=40000):
    """``[(try, order), ...]``: ``per_band`` data sets for each of :data:`RATIO_BANDS`."""
    found = {index: [] for index in range(len(RATIO_BANDS))}
    for index in range(max_tries):
        if all(len(v) >= per_band for v in found.values()):
            break
        hit = _try(seed, index, singular_values, lambda band: len(found[band]) < per_band)
        if hit is not None:
            found[hit[0]].append((index, hit[3]))
    return sorted(pick for picks in found.values() for pick in picks)


def systems_at(seed, picks, singular_values):
    """The data sets of ``picks`` (from :func:`find_picks`): ``(band, u, y, order, block_rows,
    sigma)``, the band decided anew from ``singular_values``."""
    out = []
    for index, order in picks:
        u, y = random_data(np.random.default_rng([seed, index]))
        sigma = singular_values(u, y, order, order + 4)
        out.append((band_of(sigma[order] / sigma[order - 1]), u, y, order, order + 4, sigma))
    return out


def systems_in_bands(rng, per_band, singular_values, max_tries=20000):
    """``per_band`` data sets for each of :data:`RATIO_BANDS`: a list of ``(band, u, y, order,
    block_rows, sigma)``. ``singular_values(u, y, order, block_rows)`` gives the singular
    values with which the band is decided (SLICOT's, in the tests)."""
    found = {index: [] for index in range(len(RATIO_BANDS))}
    for _ in range(max_tries):
        if all(len(v) >= per_band for v in found.values()):
            break
        u, y = random_data(rng)
        for order in rng.permutation(ORDERS):
            order = int(order)
            sigma = singular_values(u, y, order, order + 4)
            band = band_of(sigma[order] / sigma[order - 1])
            if band is not None and len(found[band]) < per_band and sigma[order - 1] / sigma[0] >= 1e-4:
                found[band].append((band, u, y, order, order + 4, sigma))
                break
    return [item for index in sorted(found) for item in found[index]]


#: ``find_picks(SEED, 125, slicot_singular_values)``: (try, order) of the 500 data sets
PICKS = [
    (0, 2), (1, 2), (2, 2), (3, 3), (4, 3), (5, 5), (6, 5), (7, 5), (8, 2), (9, 3), (10, 4), (11,
    4), (12, 5), (13, 5), (14, 4), (15, 5), (16, 3), (17, 4), (18, 3), (19, 3), (20, 5), (21, 3),
    (22, 2), (23, 5), (24, 5), (25, 4), (26, 5), (27, 5), (28, 3), (29, 4), (30, 5), (31, 5), (32,
    2), (33, 3), (34, 2), (35, 2), (36, 5), (37, 3), (38, 4), (39, 4), (40, 2), (41, 2), (42, 3),
    (43, 4), (44, 2), (45, 2), (46, 2), (47, 3), (48, 2), (49, 5), (50, 5), (51, 4), (52, 4), (53,
    5), (54, 3), (55, 5), (56, 5), (57, 3), (58, 3), (59, 3), (60, 4), (61, 5), (62, 5), (63, 5),
    (64, 3), (65, 3), (66, 5), (67, 4), (68, 2), (69, 2), (70, 5), (71, 2), (72, 3), (73, 3), (74,
    5), (75, 4), (76, 2), (77, 2), (78, 5), (79, 4), (80, 4), (81, 2), (82, 4), (83, 2), (84, 4),
    (85, 5), (86, 4), (87, 2), (88, 4), (89, 3), (90, 3), (91, 3), (92, 4), (93, 3), (94, 4), (95,
    5), (97, 3), (98, 4), (99, 4), (100, 4), (101, 5), (102, 3), (103, 5), (104, 3), (105, 5), (106,
    4), (107, 2), (108, 4), (109, 5), (110, 5), (111, 5), (112, 2), (113, 2), (114, 5), (115, 2),
    (116, 3), (117, 3), (118, 3), (119, 2), (120, 4), (121, 3), (122, 3), (123, 5), (124, 3), (125,
    3), (126, 5), (127, 2), (128, 2), (129, 2), (130, 3), (131, 4), (132, 3), (133, 4), (134, 5),
    (135, 5), (136, 3), (137, 3), (138, 5), (139, 4), (140, 4), (141, 4), (142, 3), (143, 5), (144,
    3), (145, 2), (146, 2), (147, 2), (148, 3), (149, 4), (150, 3), (151, 3), (152, 4), (153, 2),
    (154, 5), (155, 2), (156, 2), (157, 3), (158, 2), (159, 2), (160, 5), (161, 4), (162, 5), (163,
    3), (164, 2), (165, 2), (166, 3), (167, 5), (168, 5), (169, 2), (170, 4), (171, 3), (172, 5),
    (173, 5), (174, 5), (175, 3), (176, 5), (177, 4), (178, 2), (179, 5), (180, 3), (181, 5), (182,
    3), (183, 4), (184, 2), (185, 3), (186, 3), (187, 5), (188, 4), (189, 4), (190, 5), (191, 3),
    (192, 4), (193, 2), (194, 5), (195, 4), (196, 5), (197, 4), (198, 5), (199, 4), (200, 5), (201,
    5), (202, 3), (203, 3), (204, 5), (205, 3), (206, 5), (207, 5), (208, 5), (209, 3), (210, 2),
    (211, 4), (212, 3), (213, 3), (214, 5), (215, 3), (216, 3), (217, 3), (218, 2), (219, 4), (220,
    4), (221, 4), (222, 2), (223, 2), (224, 3), (225, 2), (226, 2), (227, 2), (228, 4), (229, 5),
    (230, 3), (231, 3), (232, 2), (233, 4), (234, 5), (235, 5), (236, 5), (237, 3), (238, 2), (239,
    4), (240, 2), (241, 5), (242, 5), (243, 2), (244, 2), (245, 2), (246, 5), (247, 4), (248, 4),
    (249, 4), (250, 2), (251, 3), (252, 5), (253, 2), (254, 4), (255, 5), (256, 4), (257, 5), (258,
    3), (260, 3), (261, 5), (262, 5), (263, 4), (264, 5), (265, 5), (266, 5), (267, 4), (268, 5),
    (269, 4), (270, 3), (272, 3), (273, 2), (274, 4), (275, 3), (276, 5), (277, 5), (278, 5), (280,
    5), (281, 4), (282, 5), (283, 4), (284, 2), (285, 4), (286, 5), (287, 4), (288, 5), (289, 5),
    (290, 5), (291, 3), (292, 4), (293, 4), (294, 2), (295, 5), (296, 5), (297, 4), (298, 5), (299,
    5), (301, 2), (304, 3), (306, 5), (307, 2), (308, 3), (309, 5), (310, 5), (311, 4), (313, 4),
    (315, 4), (316, 2), (317, 5), (318, 3), (319, 5), (320, 3), (321, 4), (322, 5), (323, 5), (326,
    4), (327, 5), (328, 5), (329, 4), (330, 3), (333, 4), (334, 5), (335, 4), (336, 5), (337, 4),
    (339, 5), (340, 3), (341, 5), (342, 2), (343, 5), (344, 5), (345, 4), (346, 4), (347, 5), (348,
    4), (349, 3), (350, 5), (354, 4), (358, 5), (359, 4), (363, 3), (365, 5), (367, 5), (368, 3),
    (370, 3), (371, 5), (372, 3), (374, 4), (377, 5), (379, 5), (380, 4), (382, 5), (384, 2), (385,
    3), (386, 3), (387, 4), (389, 5), (390, 5), (392, 3), (394, 2), (395, 5), (398, 3), (399, 5),
    (400, 5), (402, 5), (403, 5), (404, 2), (407, 5), (410, 5), (411, 2), (412, 4), (413, 5), (415,
    5), (416, 2), (417, 3), (418, 5), (420, 5), (466, 4), (547, 5), (552, 5), (559, 3), (634, 4),
    (737, 3), (739, 5), (747, 3), (812, 3), (956, 4), (1108, 5), (1216, 5), (1261, 4), (1279, 5),
    (1346, 5), (1350, 5), (1510, 3), (1525, 5), (1564, 4), (1635, 4), (1690, 4), (1716, 4), (1807,
    5), (1847, 5), (1937, 5), (1978, 3), (2044, 5), (2170, 4), (2179, 5), (2232, 4), (2329, 4),
    (2530, 3), (2603, 4), (2658, 4), (2705, 4), (2838, 5), (2865, 4), (2916, 4), (2986, 4), (2992,
    4), (3069, 4), (3169, 3), (3236, 5), (3338, 3), (3347, 4), (3442, 5), (3450, 3), (3453, 4),
    (3497, 5), (3529, 4), (3568, 4), (3598, 5), (3616, 3), (3765, 4), (3790, 2), (3825, 2), (3851,
    5), (4068, 3), (4177, 2), (4239, 5), (4440, 5), (4562, 3), (4576, 5), (4681, 5), (4698, 4),
    (4720, 3), (4723, 5), (4731, 4), (4761, 5), (4784, 5), (4820, 5), (4882, 2), (4992, 4), (5050,
    5), (5062, 5), (5115, 4), (5190, 4), (5207, 5), (5241, 4), (5356, 5), (5357, 4), (5426, 5),
    (5499, 3), (5522, 4), (5625, 4), (5689, 4), (5713, 5), (5766, 5), (5861, 2), (5894, 4), (5925,
    3), (6153, 4), (6156, 3), (6209, 5), (6325, 4), (6407, 4), (6430, 3), (6442, 3), (6453, 4),
    (6506, 3), (6649, 3), (6835, 5), (6966, 4), (6971, 5), (7010, 2), (7133, 3), (7164, 2), (7200,
    4), (7247, 3), (7257, 3), (7318, 4), (7458, 3), (7492, 5), (7500, 5), (7521, 3), (7562, 4),
    (7564, 5), (7587, 3), (7641, 4), (7696, 3), (7717, 3), (7858, 5), (7968, 4), (7975, 2)
]


def slicot_singular_values(u, y, order, block_rows):
    """SLICOT IB01AD's singular values (ctrlsys, the test extra)."""
    import ctrlsys

    m, l = u.shape[1], y.shape[1]
    _, _, sv, _, info = ctrlsys.ib01ad("M", "C", "N", "O", "N", "N", block_rows, m, l, np.asfortranarray(u),
                                       np.asfortranarray(y), 0.0, -1.0)
    assert info == 0
    return sv


if __name__ == "__main__":   # find PICKS again (minutes): python tests/sysid/random_systems.py
    print("PICKS =", find_picks(SEED, 125, slicot_singular_values))
