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
- RBF_PAPER (:class:`RbfPaper`): the paper's own count, the same ``l`` bells per UAV over its
  own cell with one weight per OWN action: theta is (m * l, 6), 144 weights for 3 UAVs and
  8 bells. The joint Q is the sum of the UAVs' own-action Q's (see the class).

The sums are written as ufunc reductions whose order of additions is fixed (rows added one
after the other; a 1-D ``np.add.reduce`` is numpy's pairwise sum), so that the compiled team
(:mod:`learner.compiled`) repeats them bit for bit.
"""

from __future__ import annotations

import numpy as np

from learner.game import N_ACTIONS


class Fsr:
    """Fixed sparse representation of a joint state (one-hots of each coordinate)."""

    kind = "fsr"
    sparse = True

    def __init__(self, shape: tuple[int, int, int], m: int) -> None:
        nx, ny, nz = shape
        self.per_uav = nx + ny + nz
        self.n_features = m * self.per_uav
        self.n_columns = N_ACTIONS**m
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
    """Gaussian radial basis functions of each UAV's own cell, one block per joint action.

    The bells of every cell are tabulated once (``table``, (n_cells, l), flat cell index
    ``(x * ny + y) * nz + z``), so an encoding is a look-up and the compiled team reads the
    very same numbers.
    """

    kind = "rbf"
    sparse = False

    def __init__(self, shape: tuple[int, int, int], m: int, n_centres: int, width: float) -> None:
        self.shape = tuple(int(v) for v in shape)
        self.centres = rbf_centres(shape, n_centres)
        self.width = float(width)
        self.m = m
        self.per_uav = len(self.centres)
        self.n_features = m * self.per_uav
        self.n_columns = N_ACTIONS**m
        self._inv = 1.0 / (2.0 * self.width**2)
        cells = np.array(list(np.ndindex(*self.shape)), dtype=float).reshape(-1, 3)
        d2 = ((cells[:, None, :] - self.centres[None, :, :]) ** 2).sum(axis=2)
        self.table = np.exp(-d2 * self._inv)
        self.table.flags.writeable = False

    def encode(self, state: np.ndarray | list) -> np.ndarray:
        """phi(S) (m * l,): the bells of every UAV's cell (m, 3), UAV after UAV."""
        _, ny, nz = self.shape
        s = np.asarray(state, dtype=np.int64).reshape(self.m, 3)
        return self.table[(s[:, 0] * ny + s[:, 1]) * nz + s[:, 2]].ravel()

    @staticmethod
    def q_all(theta: np.ndarray, enc: np.ndarray) -> np.ndarray:
        """Q(S, A) = phi(S) . theta[:, A] for every A, the rows added one after the other."""
        return np.add.reduce(enc[:, None] * theta, axis=0)

    @staticmethod
    def q_one(theta: np.ndarray, enc: np.ndarray, a: int) -> float:
        """Q(S, A) for the one joint action ``a``."""
        return float(np.add.reduce(enc * theta[:, a]))

    @staticmethod
    def update(theta: np.ndarray, enc: np.ndarray, a: int, step: float) -> None:
        """theta += step * phi(S, A) in column ``a``."""
        theta[:, a] += step * enc

    @staticmethod
    def td_update(theta: np.ndarray, enc: np.ndarray, a: int, target: float, alpha: float) -> None:
        """One TD step toward ``target`` for joint action ``a`` (Algorithm 1's update)."""
        col = theta[:, a]
        col += (alpha * (target - float(np.add.reduce(enc * col)))) * enc


class RbfPaper(Rbf):
    """The paper's RBF: ``l`` bells per UAV over its OWN cell, one weight per OWN action.

    ``theta`` is (m * l, 6): rows ``j * l .. (j + 1) * l`` are UAV j's weights, column ``a``
    its own action ``a`` (the paper counts 144 weights for 3 UAVs and 8 bells). UAV j's own
    value is ``q_j(s_j, a_j) = phi(s_j) . theta_j[:, a_j]``.

    The CE needs Q over joint actions: here ``Q(S, A) = sum_j q_j(s_j, a_j)``. The sum keeps
    Q linear in theta with the features ``phi(S, A)`` = UAV j's bells in the slot of its own
    action, so Algorithm 1's update ``theta += alpha * delta * phi(S, A)`` is the ordinary
    linear TD step (every UAV's slot moves by the same delta). The ARA lab's code multiplied
    the own Q's instead; a product is not linear in theta, its gradient scales each UAV's step
    by the other UAVs' values, and its order flips with their signs (two negative Q's make a
    positive product), so the argmax the closed-form CE takes would reward joint actions that
    are bad for two UAVs. With the shared reward every agent keeps the same 144 weights, so
    the agents' Q's coincide and the CE is the closed form (argmax of the sum, ties broken by
    the social convention); each agent still holds and updates its own copy.
    """

    kind = "rbf_paper"

    def __init__(self, shape: tuple[int, int, int], m: int, n_centres: int, width: float) -> None:
        super().__init__(shape, m, n_centres, width)
        self.n_columns = N_ACTIONS

    def own_q(self, theta: np.ndarray, enc: np.ndarray) -> list[np.ndarray]:
        """Every UAV's own Q's: m arrays (6,), the bells' rows added one after the other."""
        ell = self.per_uav
        out = []
        for j in range(self.m):
            rows = slice(j * ell, (j + 1) * ell)
            out.append(np.add.reduce(enc[rows, None] * theta[rows], axis=0))
        return out

    # Instance methods over Rbf's static ones (they need m and the bells per UAV); the calls
    # from an instance are the same.
    def q_all(self, theta: np.ndarray, enc: np.ndarray) -> np.ndarray:  # type: ignore[override]
        """Q(S, A) for every joint action A.

        Q(S, A) = sum_j q_j(s_j, a_j) for every joint action A (6**m,), joint-index order
        (UAV 0's action the slowest digit), added UAV after UAV.
        """
        own = self.own_q(theta, enc)
        q = own[0]
        for o in own[1:]:
            q = np.add.outer(q, o).ravel()
        return q

    def q_one(self, theta: np.ndarray, enc: np.ndarray, a: int) -> float:  # type: ignore[override]
        """Q(S, A) for the one joint action ``a``: the UAVs' own-action values summed."""
        own = self.own_q(theta, enc)
        acts = _digits(a, self.m)
        v = own[0][acts[0]]
        for j in range(1, self.m):
            v = v + own[j][acts[j]]
        return float(v)

    def update(self, theta: np.ndarray, enc: np.ndarray, a: int, step: float) -> None:  # type: ignore[override]
        """theta += step * phi(s_j) in each UAV's own-action column of ``a``."""
        ell = self.per_uav
        for j, aj in enumerate(_digits(a, self.m)):
            theta[j * ell : (j + 1) * ell, aj] += step * enc[j * ell : (j + 1) * ell]

    def td_update(  # type: ignore[override]
        self, theta: np.ndarray, enc: np.ndarray, a: int, target: float, alpha: float
    ) -> None:
        """One TD step toward ``target`` for joint action ``a``.

        delta = target - Q(S, A), every UAV's own-action slot moved by ``alpha * delta *
        phi(s_j)``.
        """
        self.update(theta, enc, a, alpha * (target - self.q_one(theta, enc, a)))


def _digits(joint: int, m: int) -> list[int]:
    """The own actions (m,) of joint action ``joint`` in team order."""
    out = [0] * m
    for j in range(m - 1, -1, -1):
        out[j] = joint % N_ACTIONS
        joint //= N_ACTIONS
    return out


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


def make_features(
    kind: str, shape: tuple[int, int, int], m: int, n_centres: int, width: float
) -> Fsr | Rbf:
    """The feature map for ``kind``.

    The feature map for ``kind`` (``fsr``, ``rbf`` or ``rbf_paper``; the baseline uses
    FSR).
    """
    if kind in ("fsr", "baseline"):
        return Fsr(shape, m)
    if kind == "rbf":
        return Rbf(shape, m, n_centres, width)
    if kind == "rbf_paper":
        return RbfPaper(shape, m, n_centres, width)
    raise ValueError(f"unknown approximation {kind!r}; expected fsr, rbf, rbf_paper or baseline")
