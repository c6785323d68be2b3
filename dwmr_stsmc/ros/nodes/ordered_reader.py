"""Messages read in a thread of their own and handed back to the executor's thread in order.

For a message whose reading takes milliseconds (the controller's reference: CDR ->
TimedPath, 3-9 ms for 15,001 poses) and would hold every callback behind it, a tick
included. The reading runs in one worker thread (numpy frees the GIL for most of it); each
outcome comes back through a guard condition, in the order the messages came, so a later
message never overtakes an earlier one that is still being read.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor


class OrderedReader:
    """``read(data)`` in a worker thread; ``on_result(result, *extra)`` or, for an exception
    among ``errors``, ``on_error(err, *extra)`` in the executor's thread, in order. Other
    exceptions are raised there, as a callback's would be."""

    def __init__(self, node, read, on_result, on_error, *, errors: tuple, name: str) -> None:
        self._read, self._on_result, self._on_error = read, on_result, on_error
        self._errors = errors
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=name)
        self._pending: list = []            # (future, extra), oldest first
        self._ready = node.create_guard_condition(self._deliver)

    def submit(self, data, *extra) -> None:
        future = self._pool.submit(self._read, data)
        self._pending.append((future, extra))
        future.add_done_callback(lambda _done: self._ready.trigger())

    def _deliver(self) -> None:
        while self._pending and self._pending[0][0].done():
            future, extra = self._pending.pop(0)
            try:
                result = future.result()
            except self._errors as err:
                self._on_error(err, *extra)
                continue
            self._on_result(result, *extra)

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
