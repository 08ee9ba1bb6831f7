"""One way for every service to answer bad input: success=false and a message, never a crash."""

from __future__ import annotations

import functools
import traceback
from collections.abc import Awaitable, Callable
from typing import Any

from rclpy.node import Node


def guarded(node: Node, callback: Callable[[Any, Any], Any]) -> Callable[[Any, Any], Any]:
    """Wrap a service callback so that exceptions become a failed response.

    ValueError (bad input) is answered with its message as is; any other exception is answered
    with its type and message and logged with a traceback. The response type must have the
    `success` and `message` fields.
    """

    @functools.wraps(callback)
    def wrapper(request: Any, response: Any) -> Any:
        try:
            return callback(request, response)
        except ValueError as error:
            response.success = False
            response.message = str(error)
            node.get_logger().warning(f"{callback.__name__}: rejected request: {error}")
        except Exception as error:  # a node never dies of a request
            response.success = False
            response.message = f"internal error: {type(error).__name__}: {error}"
            node.get_logger().error(
                f"{callback.__name__}: internal error\n{traceback.format_exc()}"
            )
        return response

    return wrapper


def guarded_async(
    node: Node, callback: Callable[[Any, Any], Awaitable[Any]]
) -> Callable[[Any, Any], Awaitable[Any]]:
    """`guarded` for `async def` service callbacks (which rclpy's executors await)."""

    @functools.wraps(callback)
    async def wrapper(request: Any, response: Any) -> Any:
        try:
            return await callback(request, response)
        except ValueError as error:
            response.success = False
            response.message = str(error)
            node.get_logger().warning(f"{callback.__name__}: rejected request: {error}")
        except Exception as error:  # a node never dies of a request
            response.success = False
            response.message = f"internal error: {type(error).__name__}: {error}"
            node.get_logger().error(
                f"{callback.__name__}: internal error\n{traceback.format_exc()}"
            )
        return response

    return wrapper
