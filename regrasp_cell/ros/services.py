"""One way for every service to answer bad input: success=false and a message, never a crash."""

from __future__ import annotations

import functools
import re
import traceback
from collections.abc import Awaitable, Callable
from typing import Any

import numpy as np
from rclpy.node import Node

_TERMINAL_CODES = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")
_OPEN3D_ERROR = re.compile(r"^\[Open3D (?:Error|ERROR)\] \(.*?\) \S+:\d+: ")
_C_SOURCE_SUFFIX = re.compile(r"(?:, at \S+\.c(?:pp)?:\d+)+$")


def error_text(error: BaseException) -> str:
    """A library error as one readable line: terminal colour codes removed, Open3D's C++
    signature and source location and rcl's `at file.c:line` trail dropped, and only the first
    line of a multi-line message (qhull's) kept."""
    text = _TERMINAL_CODES.sub("", str(error)).strip()
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    first = lines[0] if lines else type(error).__name__
    if _OPEN3D_ERROR.match(first):
        first = "Open3D: " + _OPEN3D_ERROR.sub("", first)
    return _C_SOURCE_SUFFIX.sub("", first)


def triplet_rows(values: Any, field: str, limit_name: str, limit: int) -> np.ndarray:
    """A request's row-major N x 3 float array as N rows, or ValueError naming the field: not
    a non-empty multiple of 3, more than `limit` rows (the parameter `limit_name`), or a row
    that is not finite."""
    array = np.asarray(values, dtype=float)
    if array.size == 0 or array.size % 3:
        raise ValueError(f"{field}: expected a non-empty N x 3 row-major array, got "
                         f"{array.size} values")
    rows = array.reshape(-1, 3)
    if len(rows) > limit:
        raise ValueError(f"{field}: {len(rows)} rows exceed {limit_name} {limit}")
    bad = ~np.all(np.isfinite(rows), axis=1)
    if bad.any():
        raise ValueError(f"{field}: row {int(np.flatnonzero(bad)[0])} is not finite")
    return rows


def _failed(node: Node, name: str, response: Any, error: Exception) -> Any:
    """Fill a failed response: a ValueError's message as is, anything else as an internal error
    (logged with its traceback). The response type must have `success` and `message`."""
    response.success = False
    if isinstance(error, ValueError):
        response.message = error_text(error)
        node.get_logger().warning(f"{name}: rejected request: {response.message}")
    else:
        response.message = f"internal error: {type(error).__name__}: {error_text(error)}"
        node.get_logger().error(f"{name}: internal error\n{traceback.format_exc()}")
    return response


def guarded(node: Node, callback: Callable[[Any, Any], Any]) -> Callable[[Any, Any], Any]:
    """Wrap a service callback so that exceptions become a failed response."""

    @functools.wraps(callback)
    def wrapper(request: Any, response: Any) -> Any:
        try:
            return callback(request, response)
        except Exception as error:  # a node never dies of a request
            return _failed(node, callback.__name__, response, error)

    return wrapper


def guarded_async(
    node: Node, callback: Callable[[Any, Any], Awaitable[Any]]
) -> Callable[[Any, Any], Awaitable[Any]]:
    """`guarded` for `async def` service callbacks (which rclpy's executors await)."""

    @functools.wraps(callback)
    async def wrapper(request: Any, response: Any) -> Any:
        try:
            return await callback(request, response)
        except Exception as error:  # a node never dies of a request
            return _failed(node, callback.__name__, response, error)

    return wrapper
