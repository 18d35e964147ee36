"""The control grid of the live fit (geometry/frame_fit.py): nodes on a regular grid over the
image, their bilinear interpolation to pixels, the thin plate of a smooth field over them, and
the banded normal equations of the nodes' translations."""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse


def _axis(length: int, spacing: float) -> np.ndarray:
    count = max(2, int(np.ceil((length - 1) / spacing)) + 1)
    return np.linspace(0.0, length - 1.0, count)


def _weights_1d(positions: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    step = axis[1] - axis[0]
    index = np.clip(np.floor((positions - axis[0]) / step), 0, len(axis) - 2).astype(int)
    fraction = np.clip((positions - axis[index]) / step, 0.0, 1.0)
    return index, fraction


class ControlGrid:
    """Nodes on a regular grid over a width x height image; ``basis`` interpolates them to
    pixels (N x K sparse, bilinear), ``edges`` are the pairs of neighbouring nodes,
    ``neighbour_mean`` (K x K sparse) averages each node's neighbours, ``stretching`` (K x K)
    sums the squared differences of neighbours and ``bending`` (K x K) their squared second
    differences along rows and columns."""

    def __init__(self, width: int, height: int, spacing_px: float) -> None:
        self.spacing_px = spacing_px
        self.u_axis, self.v_axis = _axis(width, spacing_px), _axis(height, spacing_px)
        self.shape = (len(self.v_axis), len(self.u_axis))
        self.size = self.shape[0] * self.shape[1]
        index = np.arange(self.size).reshape(self.shape)
        pairs = np.concatenate(
            [
                np.stack([index[:, :-1].ravel(), index[:, 1:].ravel()], 1),
                np.stack([index[:-1].ravel(), index[1:].ravel()], 1),
            ]
        )
        self.edges = pairs
        adjacency = scipy.sparse.coo_matrix(
            (np.ones(2 * len(pairs)), (pairs.ravel(), pairs[:, ::-1].ravel())),
            shape=(self.size, self.size),
        ).tocsr()
        neighbours = adjacency.sum(axis=1).A1
        self.neighbour_mean = scipy.sparse.diags(1.0 / neighbours) @ adjacency
        self.stretching = np.diag(neighbours) - adjacency.toarray()
        triples = np.concatenate(
            [
                np.stack([index[:, :-2].ravel(), index[:, 1:-1].ravel(), index[:, 2:].ravel()], 1),
                np.stack([index[:-2].ravel(), index[1:-1].ravel(), index[2:].ravel()], 1),
            ]
        )
        second = scipy.sparse.csr_matrix(
            (
                np.tile([1.0, -2.0, 1.0], len(triples)),
                (np.repeat(np.arange(len(triples)), 3), triples.ravel()),
            ),
            shape=(len(triples), self.size),
        )
        self.bending = (second.T @ second).toarray()

    def interpolation(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The four nodes around each pixel (N, 4) and their bilinear weights (N, 4)."""
        column, fu = _weights_1d(uv[:, 0], self.u_axis)
        row, fv = _weights_1d(uv[:, 1], self.v_axis)
        width = self.shape[1]
        nodes = np.stack(
            [
                row * width + column,
                row * width + column + 1,
                (row + 1) * width + column,
                (row + 1) * width + column + 1,
            ],
            1,
        )
        weights = np.stack([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv], 1)
        return nodes, weights

    def smooth_fields(
        self,
        basis: scipy.sparse.csr_matrix,
        values: np.ndarray,
        weights: np.ndarray,
        value_scale: float,
        smoothness: float,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The nodes (K,) of two smooth fields through ``values`` at the points of ``basis``
        (weighted least squares: residuals over ``value_scale`` times ``weights``; a faint pull
        of every node to zero): a thin plate (neighbours' second differences over
        ``smoothness``), which beyond the points continues their slope, and a membrane (their
        differences), which levels off there."""
        weighted = scipy.sparse.diags(weights) @ basis
        data = (basis.T @ weighted).toarray() / value_scale**2
        rhs = weighted.T @ values / value_scale**2
        fields = []
        for regulariser in (self.bending, self.stretching):
            normal = data + regulariser / smoothness**2
            normal[np.diag_indices_from(normal)] += 1e-6 / smoothness**2
            fields.append(_solve_symmetric(normal, rhs))
        return fields[0], fields[1]

    def basis(self, uv: np.ndarray) -> scipy.sparse.csr_matrix:
        nodes, weights = self.interpolation(uv)
        points = np.repeat(np.arange(len(uv)), 4)
        return scipy.sparse.csr_matrix(
            (weights.ravel(), (points, nodes.ravel())), shape=(len(uv), self.size)
        )


def _solve_symmetric(normal: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """x of normal x = rhs (Cholesky; least squares where normal is singular)."""
    try:
        factor = scipy.linalg.cho_factor(normal, lower=True, check_finite=False)
        return scipy.linalg.cho_solve(factor, rhs, check_finite=False)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(normal, rhs, rcond=None)[0]


# the entries (i, j), i >= j, of the symmetric per-point 3 x 3 normal block
BLOCKS = ((0, 0), (1, 1), (2, 0), (2, 1), (2, 2))


class BandedNormal:
    """The normal equations of the node translations, unknowns node-major (3 k + axis), in
    the banded storage of scipy.linalg.solveh_banded (lower form): a node couples only with
    the nodes one grid row or column away. Where each point's and each grid edge's terms land
    is worked out once, so that a frame's matrix is one sparse product and one bincount."""

    def __init__(self, grid: ControlGrid, uv: np.ndarray) -> None:
        self.size = grid.size
        columns = 3 * self.size
        self._shape = (3 * (grid.shape[1] + 1) + 3, columns)
        nodes, weights = grid.interpolation(uv)
        first, second = nodes[:, :, None], nodes[:, None, :]  # node pairs (a, b)
        product = (weights[:, :, None] * weights[:, None, :]).reshape(len(uv), 16)
        positions, coefficients = [], []
        for i, j in BLOCKS:
            rows, cols = 3 * first + i, 3 * second + j
            if i == j:
                keep = (rows >= cols).reshape(len(uv), 16)
                coefficients.append(np.where(keep, product, 0.0))
            else:  # each pair's entry or its mirror, whichever is in the lower triangle
                lower = 3 * first + i >= 3 * second + j
                rows = np.where(lower, 3 * first + i, 3 * second + j)
                cols = np.where(lower, 3 * second + j, 3 * first + i)
                coefficients.append(product)
            rows, cols = np.broadcast_arrays(rows, cols)
            flat = np.where(rows >= cols, (rows - cols) * columns + cols, 0)
            positions.append(flat.reshape(len(uv), 16))
        self._size = self._shape[0] * columns
        # banded storage = this map @ the per-point entries (BLOCKS, point-major within each)
        entries = np.repeat(np.arange(len(BLOCKS) * len(uv)), 16)
        self._points_to_banded = scipy.sparse.csr_matrix(
            (np.stack(coefficients).ravel(), (np.stack(positions).ravel(), entries)),
            shape=(self._size, len(BLOCKS) * len(uv)),
        )
        # each edge (a, b), a < b, adds w to (a, a) and (b, b) and -w to (b, a), per axis
        low, high = grid.edges.min(axis=1), grid.edges.max(axis=1)
        axes = np.arange(3)[:, None]
        self._edge_positions = np.concatenate(
            [3 * low + axes, 3 * high + axes, 3 * (high - low) * columns + 3 * low + axes],
            axis=1,
        ).ravel()  # (axis, [diagonal a | diagonal b | off-diagonal], edge)
        self._edge_signs = np.tile(np.repeat([1.0, 1.0, -1.0], len(low)), 3)

    def solve(
        self,
        blocks: dict[tuple[int, int], np.ndarray],
        rhs: np.ndarray,
        node_weight: float,
        edge_weights: np.ndarray,
    ) -> np.ndarray:
        """Solve (R + sum_i B_i^T M_i B_i) g = rhs; ``blocks`` holds the per-point entries
        ``BLOCKS`` of the symmetric 3 x 3 M_i; R is ``node_weight`` on every unknown plus the
        membrane of the grid's edges, each weighted by ``edge_weights`` (E,); ``rhs`` and the
        result (K, 3)."""
        banded = self._points_to_banded @ np.concatenate([blocks[key] for key in BLOCKS])
        banded += np.bincount(
            self._edge_positions,
            self._edge_signs * np.tile(np.tile(edge_weights, 3), 3),
            minlength=self._size,
        )
        banded[: 3 * self.size] += node_weight
        solution = scipy.linalg.solveh_banded(
            banded.reshape(self._shape), rhs.reshape(-1), lower=True, check_finite=False
        )
        return solution.reshape(self.size, 3)
