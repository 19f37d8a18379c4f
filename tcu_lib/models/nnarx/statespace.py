r"""The fixed matrices of the NNARX state-space form, eq. (8), and the state of eq. (7).

With the blocks :math:`z_{i,k} = [y_{k-N+i};\ u_{k-N-1+i}]`, :math:`i = 1..N` (eq. 7), the state
:math:`x_k = [z_{1,k}; \dots; z_{N,k}]` is a window of measured past outputs and inputs, and the NNARX is
:math:`x_{k+1} = A x_k + B_u u_k + B_x \eta(x_k, u_k)`, :math:`y_k = C x_k` with 0/1 matrices
(``docs/nnarx.md`` writes them out).
"""

from __future__ import annotations

import numpy as np
import torch


def state_space_matrices(N: int, n_y: int = 1, n_u: int = 2) -> tuple[np.ndarray, ...]:
    r"""The fixed 0/1 matrices :math:`A, B_u, B_x, C` of eq. (8) for the state ordering of eq. (7).

    .. math::

        A = S_N \otimes I_{n_y+n_u}, \quad
        B_u = e_N \otimes \begin{bmatrix} 0_{n_y \times n_u} \\ I_{n_u} \end{bmatrix}, \quad
        B_x = e_N \otimes \begin{bmatrix} I_{n_y} \\ 0_{n_u \times n_y} \end{bmatrix}, \quad
        C = e_N^\top \otimes \begin{bmatrix} I_{n_y} & 0_{n_y \times n_u} \end{bmatrix}

    :math:`S_N` has ones on the first superdiagonal (block shift :math:`z_{i,k+1} = z_{i+1,k}`) and
    :math:`e_N` is the N-th unit vector: the new last block is :math:`[\eta(x_k,u_k); u_k] = [y_{k+1}; u_k]`
    and :math:`C` reads :math:`y_k` from the last block.

    Parameters
    ----------
    N : int
        Number of past outputs in the state (>= 1).
    n_y, n_u : int
        Numbers of outputs and inputs (>= 1).

    Returns
    -------
    A : ndarray, shape (nx, nx)
    B_u : ndarray, shape (nx, n_u)
    B_x : ndarray, shape (nx, n_y)
    C : ndarray, shape (n_y, nx)
        With ``nx = N * (n_y + n_u)``, float64.
    """
    for name, v in (("N", N), ("n_y", n_y), ("n_u", n_u)):
        if not isinstance(v, int | np.integer) or isinstance(v, bool) or v < 1:
            raise ValueError(f"state_space_matrices: {name} must be an integer >= 1, got {v!r}")
    nz = n_y + n_u
    S_N = np.eye(N, k=1)
    e_N = np.zeros((N, 1))
    e_N[-1, 0] = 1.0
    A = np.kron(S_N, np.eye(nz))
    B_u = np.kron(e_N, np.vstack([np.zeros((n_y, n_u)), np.eye(n_u)]))
    B_x = np.kron(e_N, np.vstack([np.eye(n_y), np.zeros((n_u, n_y))]))
    C = np.kron(e_N.T, np.hstack([np.eye(n_y), np.zeros((n_y, n_u))]))
    return A, B_u, B_x, C


def state_from_history(y_past, u_past):
    r"""NNARX state :math:`x_k` of eq. (7) from measured past data (chronological order).

    Parameters
    ----------
    y_past : array or Tensor, shape (..., N) or (..., N, n_y)
        :math:`[y_{k-N+1}, \dots, y_k]` (oldest first, the last entry is the current measurement).
    u_past : array or Tensor, shape (..., N, n_u)
        :math:`[u_{k-N}, \dots, u_{k-1}]` (oldest first; the input :math:`u_k` is not part of the state).

    Returns
    -------
    x : same type as ``u_past``, shape (..., N * (n_y + n_u))
        :math:`[z_1; \dots; z_N]` with :math:`z_i = [y_{k-N+i}; u_{k-N-1+i}]`.
    """
    is_torch = isinstance(u_past, torch.Tensor) or isinstance(y_past, torch.Tensor)
    lib_cat = torch.cat if is_torch else np.concatenate
    if is_torch:
        y_past = torch.as_tensor(y_past, dtype=torch.float64)
        u_past = torch.as_tensor(u_past, dtype=torch.float64)
    else:
        y_past = np.asarray(y_past, dtype=float)
        u_past = np.asarray(u_past, dtype=float)
    if u_past.ndim < 2:
        raise ValueError("state_from_history: u_past must have shape (..., N, n_u), got "
                         f"{tuple(u_past.shape)}")
    if y_past.ndim == u_past.ndim - 1:  # (..., N): one output
        y_past = y_past[..., None]
    N = u_past.shape[-2]
    if y_past.shape[:-1] != u_past.shape[:-1]:
        raise ValueError(f"state_from_history: y_past has shape {tuple(y_past.shape)} and u_past "
                         f"{tuple(u_past.shape)}; expected the same leading shape (..., N={N})")
    # z_i = [y_{k-N+i}; u_{k-N-1+i}]  (eq. 7): row i-1 of both chronological arrays, output first
    z = lib_cat([y_past, u_past], -1)
    return z.reshape(*z.shape[:-2], N * z.shape[-1])
