"""Gaussian radial-basis-function network (38)-(40) with the weight law (47), corrected.

Cao et al. (2020), eqs. (38)-(40), (47):
sigma_k(x) = exp(-|x - c_k|^2 / b_k^2), f_hat = W_hat . sigma(x), and, for the estimate W_hat
(the printed (47) is the law for W_tilde = W - W_hat; the sign flips, see the design note),

    W_hat_dot = -gamma_W rho S sigma(x).

The paper gives neither the number of nodes nor the centres, widths or initial weights. The
layout used here is the common one of adaptive RBF control (J. Liu, *Radial Basis Function (RBF)
Neural Network Control for Mechanical Systems*, Springer 2013, ch. 3-4): ``n`` nodes whose
centres are evenly spaced on the diagonal of the input box, c_k = (c_min + k (c_max - c_min) /
(n - 1)) (1, ..., 1), one common width b, all weights starting at ``W_0``. With the inputs being
velocities of order 1 m/s or rad/s, centres on [-2, 2] and b = 2 keep every node active over the
operating range. All of these are parameters of the controller.

Standard library only: this module is bundled into the FMUs.
"""

from __future__ import annotations

import math
from typing import List, Optional, Sequence, Tuple


class RbfNetwork:
    """One-output RBF network with a diagonal centre layout (pure, no FMI).

    Parameters
    ----------
    n_inputs : int
        Dimension of the input x.
    n_nodes : int
        Number of hidden nodes (>= 1).
    c_min, c_max : float
        Range of the centres (equal spacing; one node sits at the midpoint if ``n_nodes = 1``).
    width : float
        Width b > 0 of every Gaussian (same unit as x).
    w0 : float
        Initial value of every weight.
    """

    #: FMU state schema (components.state.shape_problem): attributes that a restored state
    #: holds exactly as this FMU builds them (the network's layout)
    STATE_FIXED = frozenset({
        "n_inputs", "n_nodes", "centres", "inv_b2", "nodes"})

    def __init__(self, n_inputs: int, n_nodes: int, c_min: float, c_max: float,
                 width: float, w0: float = 0.0) -> None:
        self.n_inputs = n_inputs
        self.n_nodes = n_nodes
        if n_nodes == 1:
            self.centres = [0.5 * (c_min + c_max)]
        else:
            step = (c_max - c_min) / (n_nodes - 1)
            self.centres = [c_min + k * step for k in range(n_nodes)]
        self.inv_b2 = 1.0 / (width * width)
        self.weights: List[float] = [float(w0)] * n_nodes
        # (c_k, n c_k) per node: the constant part of |x - c_k|^2 in activations (immutable)
        self.nodes: Tuple[Tuple[float, float], ...] = tuple((c, n_inputs * c)
                                                           for c in self.centres)

    def activations(self, x: Sequence[float]) -> List[float]:
        """sigma(x) of (39): one Gaussian per node, each in (0, 1].

        The centres lie on the diagonal, c_k (1, ..., 1), so
        |x - c_k|^2 = sum(x_i^2) - 2 c_k sum(x_i) + n c_k^2: two sums instead of n per node;
        the exponent -(s2 - c (2 s1 - n c)) / b^2 is computed as (c (2 s1 - n c) - s2) / b^2,
        the same number (IEEE negation of a difference is exact).
        """
        s1 = 0.0
        s2 = 0.0
        for xi in x:
            s1 += xi
            s2 += xi * xi
        return self.activations_from_sums(s1, s2, len(x))

    def activations_from_sums(self, s1: float, s2: float, n: Optional[int] = None
                              ) -> List[float]:
        """sigma(x) of (39) from s1 = sum(x_i) and s2 = sum(x_i^2) (x of ``n`` inputs).

        With the sums taken left to right, as :meth:`activations` takes them (the sign of a
        zero sum does not matter: it cannot change an exponent), sigma is the same to the bit.
        """
        exp, inv_b2 = math.exp, self.inv_b2
        s1_2 = 2.0 * s1
        if n is None or n == self.n_inputs:
            return [exp((c * (s1_2 - nc) - s2) * inv_b2) for c, nc in self.nodes]   # (39)
        return [exp((c * (s1_2 - n * c) - s2) * inv_b2) for c in self.centres]     # (39)

    def estimate(self, s1: float, s2: float) -> Tuple[List[float], float]:
        """The activations sigma (39) and f_hat = W_hat . sigma (40) in one pass, from s1, s2.

        The same numbers as :meth:`activations_from_sums` (``n`` the network's inputs) and
        :meth:`output`.
        """
        exp, inv_b2 = math.exp, self.inv_b2
        s1_2 = 2.0 * s1
        sigma: List[float] = []
        append = sigma.append
        f_hat = 0.0
        for (c, nc), w in zip(self.nodes, self.weights):
            s = exp((c * (s1_2 - nc) - s2) * inv_b2)                          # (39)
            append(s)
            f_hat += w * s                                                    # (40)
        return sigma, f_hat

    def output(self, sigma: Sequence[float]) -> float:
        """f_hat = W_hat . sigma of (40) (summed left to right, as :meth:`estimate` sums)."""
        f_hat = 0.0
        for w, s in zip(self.weights, sigma):
            f_hat += w * s
        return f_hat

    def weight_norm(self) -> float:
        """|W_hat|, the Euclidean norm of the weights (summed left to right)."""
        acc = 0.0
        for w in self.weights:
            acc += w * w
        return math.sqrt(acc)

    def update(self, sigma: Sequence[float], gain: float, h: float) -> float:
        """W_hat += h * gain * sigma (forward Euler of W_hat_dot = gain * sigma).

        For (47) corrected, ``gain = -gamma_W rho S``. Returns the new |W_hat| (the same
        number as :meth:`weight_norm`, summed in the same pass).
        """
        hg = h * gain
        weights: List[float] = []
        append = weights.append
        acc = 0.0
        for w, s in zip(self.weights, sigma):
            w += hg * s
            append(w)
            acc += w * w
        self.weights = weights
        return math.sqrt(acc)
