"""Linear Q with one block of parameters per joint action: FSR and RBF (paper eqs. 10 to 12).

``theta`` is stored as a (n_features, n_actions) matrix: column ``A`` is the block of joint
action ``A`` (the paper's column vector of size ``D * |A|`` is ``theta.ravel(order="F")``).
Then Q(S, .) for all joint actions at once is a gather (FSR: sum of the active rows) or a
vector-matrix product (RBF), and the update of Algorithm 1 touches column ``A`` only.

- FSR (RLPy's IndependentDiscretization): for every UAV one one-hot of x, of y and of z,
  concatenated: D = m (X + Y + Z) features of which 3 m are active (value 1).
- RBF: Gaussian bells ``exp(-|s_j - c_l|^2 / (2 mu^2))`` of each UAV's own cell ``s_j`` (in
  cell units) at ``l`` centres, for every UAV: D = m * l dense features. The ``l`` centres are
  spread over the grid box (a 2 x 2 x 2 lattice at the quarter points for ``l = 8``, the ARA
  lab's choice; otherwise a deterministic low-discrepancy set), all of width ``mu``.
"""

from __future__ import annotations

import numpy as np


class Fsr:
    """Fixed sparse representation of a joint state (one-hots of each coordinate)."""

    kind = "fsr"
    sparse = True

    def __init__(self, shape: tuple[int, int, int], m: int) -> None:
        nx, ny, nz = shape
        self.per_uav = nx + ny + nz
        self.n_features = m * self.per_uav
        self._off = np.array(
            [
                [i * self.per_uav, i * self.per_uav + nx, i * self.per_uav + nx + ny]
                for i in range(m)
            ],
            dtype=np.int64,
        )
        self._offl = self._off.tolist()
        # Encodings of joint states given as cell tuples, by state: an agent meets the same
        # few joint states again and again (read-only arrays, shared by every caller).
        self._cache: dict[tuple, np.ndarray] = {}

    def encode(self, state: np.ndarray | list) -> np.ndarray:
        """The active feature indices (3 m,) of a joint state (m, 3) (array or cell tuples)."""
        if isinstance(state, np.ndarray):
            return (self._off + state.astype(np.int64, copy=False)).ravel()
        key = tuple(state)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        offs = self._offl
        enc = np.array(
            [
                o + int(c)
                for off, cell in zip(offs, state, strict=True)
                for o, c in zip(off, cell, strict=True)
            ],
            dtype=np.int64,
        )
        enc.flags.writeable = False
        if len(self._cache) > 500_000:
            self._cache.clear()
        self._cache[key] = enc
        return enc

    @staticmethod
    def q_all(theta: np.ndarray, enc: np.ndarray) -> np.ndarray:
        """Q(S, A) for every column A of ``theta``.

        The active rows (3 m, n_actions) summed row after row (``take`` is the same gather as
        ``theta[enc]``, without the fancy-index dispatch: the same sums, bit for bit).
        """
        return np.add.reduce(theta.take(enc, axis=0), axis=0)

    @staticmethod
    def q_one(theta: np.ndarray, enc: np.ndarray, a: int) -> float:
        """Q(S, A) for the one joint action ``a``."""
        return float(theta[enc, a].sum())

    @staticmethod
    def update(theta: np.ndarray, enc: np.ndarray, a: int, step: float) -> None:
        """theta += step * phi(S, A): add ``step`` to the active rows of column ``a``."""
        theta[enc, a] += step

    @staticmethod
    def td_update(theta: np.ndarray, enc: np.ndarray, a: int, target: float, alpha: float) -> None:
        """One TD step toward ``target`` for joint action ``a`` (Algorithm 1's update).

        The active entries of column ``a`` gathered once, moved, written back (the same sums as
        ``col[enc] += ...``, one gather fewer).
        """
        col = theta[:, a]
        v = col[enc]
        # np.add.reduce is what ndarray.sum runs, without its Python wrapper: the same sum.
        v += alpha * (target - np.add.reduce(v))
        col[enc] = v


class Rbf:
    """Gaussian radial basis functions of each UAV's own cell, one block per joint action."""

    kind = "rbf"
    sparse = False

    def __init__(self, shape: tuple[int, int, int], m: int, n_centres: int, width: float) -> None:
        self.centres = rbf_centres(shape, n_centres)
        self.width = float(width)
        self.m = m
        self.per_uav = len(self.centres)
        self.n_features = m * self.per_uav
        self._inv = 1.0 / (2.0 * self.width**2)

    def encode(self, state: np.ndarray) -> np.ndarray:
        """phi(S) (m * l,): the bells of every UAV's cell, UAV after UAV."""
        s = np.asarray(state, dtype=float)
        d2 = ((s[:, None, :] - self.centres[None, :, :]) ** 2).sum(axis=2)
        return np.exp(-d2 * self._inv).ravel()

    @staticmethod
    def q_all(theta: np.ndarray, enc: np.ndarray) -> np.ndarray:
        return enc @ theta

    @staticmethod
    def q_one(theta: np.ndarray, enc: np.ndarray, a: int) -> float:
        return float(enc @ theta[:, a])

    @staticmethod
    def update(theta: np.ndarray, enc: np.ndarray, a: int, step: float) -> None:
        """theta += step * phi(S, A) in column ``a``."""
        theta[:, a] += step * enc

    @staticmethod
    def td_update(theta: np.ndarray, enc: np.ndarray, a: int, target: float, alpha: float) -> None:
        """One TD step toward ``target`` for joint action ``a`` (Algorithm 1's update)."""
        col = theta[:, a]
        col += (alpha * (target - float(enc @ col))) * enc


def rbf_centres(shape: tuple[int, int, int], n: int) -> np.ndarray:
    """``n`` centres (n, 3) in cell coordinates spread over a grid of ``shape``."""
    hi = np.array(shape, dtype=float) - 1.0
    if n == 8:
        q = np.array([0.25, 0.75])
        unit = np.array([[a, b, c] for a in q for b in q for c in q])
    else:
        # Halton points in bases 2, 3, 5: deterministic and evenly spread.
        def halton(i: int, base: int) -> float:
            f, r = 1.0, 0.0
            while i > 0:
                f /= base
                r += f * (i % base)
                i //= base
            return r

        unit = np.array([[halton(i + 1, b) for b in (2, 3, 5)] for i in range(n)])
    return unit * hi[None, :]


def make_features(kind: str, shape: tuple[int, int, int], m: int, n_centres: int, width: float):
    """The feature map for ``kind`` (``fsr`` or ``rbf``; the baseline uses FSR)."""
    if kind in ("fsr", "baseline"):
        return Fsr(shape, m)
    if kind == "rbf":
        return Rbf(shape, m, n_centres, width)
    raise ValueError(f"unknown approximation {kind!r}; expected fsr, rbf or baseline")
