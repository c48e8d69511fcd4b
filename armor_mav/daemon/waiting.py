"""What the mission awaits: futures and vehicle-state conditions, each ended early by a stop request.

Conditions are re-checked when the receive path reports a changed vehicle state
(:meth:`Waits.changed`), not by polling.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from typing import NoReturn

from armor_mav.daemon.phases import EXIT_ERROR, Stop


class Waits:
    def __init__(self) -> None:
        self.stop_request: tuple[int, str] | None = None
        self._stopped: asyncio.Future | None = None
        self._conditions: list[tuple[Callable[[], bool], asyncio.Future]] = []

    def start(self) -> None:
        """Bind to the running event loop (call once, from inside it, before waiting)."""
        self._stopped = asyncio.get_running_loop().create_future()
        if self.stop_request is not None:
            self._stopped.set_result(None)

    def request_stop(self, code: int, reason: str) -> None:
        """Ask the mission to end with ``code``; the first request wins."""
        if self.stop_request is None:
            self.stop_request = (code, reason)
        if self._stopped is not None and not self._stopped.done():
            self._stopped.set_result(None)

    def check(self) -> None:
        """Raise :class:`Stop` if a stop was requested."""
        if self.stop_request is not None:
            raise Stop(*self.stop_request)

    def changed(self) -> None:
        """The vehicle state changed: resolve the conditions that now hold."""
        for cond, fut in self._conditions:
            if fut.done():
                continue
            try:
                if cond():
                    fut.set_result(True)
            except Exception as e:  # the condition itself failed: the waiting mission gets the error
                fut.set_exception(e)

    async def done(self, fut: asyncio.Future, timeout: float, interruptible: bool = True) -> bool:
        """Wait up to ``timeout`` s for ``fut``; True once it is done, False on time-out. When
        ``interruptible``, a stop request raises :class:`Stop` instead."""
        if fut.done():
            return True
        if interruptible:
            self.check()
        assert self._stopped is not None, "Waits.start() was not called"
        await asyncio.wait({fut, self._stopped} if interruptible else {fut},
                           timeout=None if math.isinf(timeout) else timeout, return_when=asyncio.FIRST_COMPLETED)
        if fut.done():
            return True
        if interruptible:
            self.check()
        return False

    async def holds(self, cond: Callable[[], bool], timeout: float) -> bool:
        """Wait up to ``timeout`` s for ``cond()``; True once it holds, False on time-out; a stop request raises."""
        self.check()
        if not cond():
            fut = asyncio.get_running_loop().create_future()
            entry = (cond, fut)
            self._conditions.append(entry)
            try:
                if not await self.done(fut, timeout):
                    return False
                fut.result()  # re-raises a condition that failed
            finally:
                self._conditions.remove(entry)
        self.check()
        return True

    async def until(self, cond: Callable[[], bool], timeout: float, what: str, code: int = EXIT_ERROR) -> None:
        """Wait for ``cond()``; raise Stop(``code``) after ``timeout`` s, or the stop request's Stop."""
        if not await self.holds(cond, timeout):
            raise Stop(code, f"timed out waiting for {what}")

    async def sleep(self, seconds: float) -> None:
        """Sleep ``seconds``; a stop request ends it at once with its :class:`Stop`."""
        await self.done(asyncio.get_running_loop().create_future(), seconds)

    async def stopped(self) -> NoReturn:
        """Wait for a stop request and raise its :class:`Stop`."""
        assert self._stopped is not None, "Waits.start() was not called"
        await self._stopped
        assert self.stop_request is not None
        raise Stop(*self.stop_request)
