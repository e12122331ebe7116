"""Row-stacked fields and the matrix products on them.

The propagation holds one field as an ``(n, n)`` array and a batch of ``B`` fields as one
``(n, B, n)`` array, ``[row, field, column]``, so that both sides of a separable
transform are one large GEMM each, with no transpose in between: ``M @ F_b`` for every
``b`` is ``M @ stack.reshape(n, B * n)`` and ``F_b @ N`` is ``stack.reshape(B * n, n) @ N``.
Masks are ``(n, n)``; :func:`rows` lays one against either form.

Every product of the propagation goes through :func:`matmul`, so that
:func:`recording` can collect exactly the products a bench computes and the benchmark
(``darkhole_ros.benchmarks.optics``) can time them alone. A batch's intermediate stacks
live in a :class:`Workspace`, kept between calls.
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Iterator

import numpy as np

__all__ = ["Workspace", "left", "matmul", "recording", "right", "rows", "transmission_pairs", "transmit"]

_log: list[tuple[np.ndarray, np.ndarray]] | None = None

# Up to 128 KiB in complex128 (glibc's default mmap threshold): an array this small comes
# from recently freed heap memory, with no page fault and warm in cache; it is not kept.
_FRESH_SIZE = 8192


def matmul(a: np.ndarray, b: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``a @ b`` (into ``out`` when given); inside :func:`recording`, copies of both
    operands are kept too."""
    if _log is not None:
        _log.append((a.copy(order="K"), b.copy(order="K")))
    return np.matmul(a, b, out=out)


@contextlib.contextmanager
def recording() -> Iterator[list[tuple[np.ndarray, np.ndarray]]]:
    """Collect the operands of every :func:`matmul` called in the block, in call order.

    Yields
    ------
    list of (ndarray, ndarray)
        Filled as the block runs; each pair keeps its operands' memory layout.
    """
    global _log
    previous, _log = _log, []
    try:
        yield _log
    finally:
        _log = previous


def left(matrix: np.ndarray, stack: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``matrix @ F_b`` for each field of ``stack`` (one field or a row-stacked batch),
    into the C-contiguous ``out`` when given."""
    if stack.ndim == 2:
        return matmul(matrix, stack, out)
    shape = matrix.shape[:1] + stack.shape[1:]
    flat = None if out is None else out.reshape(shape[0], -1)
    return matmul(matrix, stack.reshape(stack.shape[0], -1), flat).reshape(shape)


def right(stack: np.ndarray, matrix: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``F_b @ matrix`` for each field of ``stack`` (one field or a row-stacked batch),
    into the C-contiguous ``out`` when given."""
    if stack.ndim == 2:
        return matmul(stack, matrix, out)
    shape = stack.shape[:-1] + matrix.shape[1:]
    flat = None if out is None else out.reshape(-1, shape[-1])
    return matmul(stack.reshape(-1, stack.shape[-1]), matrix, flat).reshape(shape)


def rows(mask: np.ndarray, stack: np.ndarray) -> np.ndarray:
    """An ``(n, ...)`` mask laid against ``stack``: itself for one field, ``(n, 1, ...)``
    for a row-stacked batch."""
    return mask if stack.ndim == mask.ndim else mask[:, None]


def transmission_pairs(mask: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """``(n, 2n)`` real ``mask`` repeated for the real and imaginary parts (:func:`transmit`)."""
    return np.repeat(mask, 2, axis=-1).astype(dtype)


def transmit(stack: np.ndarray, pairs: np.ndarray) -> None:
    """Multiply C-contiguous complex fields in place by a real mask, given as pairs.

    The product runs on the real view, real times real: a complex times a real mask
    would cast the mask to complex on every call.
    """
    parts = stack.view(stack.real.dtype)
    parts *= rows(pairs, stack)


class Workspace(threading.local):
    """Work arrays kept between calls: one per name, per thread, grown to the largest
    size asked for (a batch chunk, or the Jacobian's stack of pokes).

    A new array of a batch's size (megabytes) is mapped afresh by the allocator on every
    call and costs a page fault per 4 KiB: 37 per image at batch 64, which took longer
    than the matrix products did (measured). An array is valid until its name is asked
    for again; nothing handed to a caller may be one.
    """

    def __init__(self) -> None:
        self._buffers: dict[tuple[str, np.dtype], np.ndarray] = {}  # flat, grown
        self._last: dict[str, np.ndarray] = {}  # the view handed out last, per name

    def __reduce__(self) -> tuple[type, tuple]:
        return type(self), ()  # a copy or a pickle starts empty

    def out(self, name: str, shape: tuple[int, ...], *types: np.ndarray | np.dtype) -> np.ndarray | None:
        """The work array ``name`` for a result of ``shape``, of the type ``types`` promote
        to (contents undefined); None when small: let numpy allocate it."""
        size = math.prod(shape)
        if size <= _FRESH_SIZE:
            return None
        array = self._last.get(name)
        dtype = np.result_type(*types)
        if array is None or array.shape != shape or array.dtype != dtype:
            buffer = self._buffers.get((name, dtype))
            if buffer is None or buffer.size < size:
                buffer = self._buffers[name, dtype] = np.empty(size, dtype)
            array = self._last[name] = buffer[:size].reshape(shape)
        return array

    def array(self, name: str, shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray:
        """:meth:`out`, or a new array when that is None."""
        array = self.out(name, shape, dtype)
        return np.empty(shape, dtype) if array is None else array
