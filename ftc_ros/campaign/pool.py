"""Where a campaign's cases run: a local process pool, or a Dask distributed cluster.

Both take the cases still to run and call ``on_row(row)`` in the driver as each
result arrives (the driver commits it at once).

Local pool: ``n`` forked worker processes, each fed chunks of cases over a pipe; a
worker reports each case as it starts and as it ends, so when one dies (a segfault,
``os._exit``) the driver knows which case killed it. That case is retried (at most
:data:`RETRIES` times, then recorded ``crashed``), the rest of its chunk goes back to
the queue, and a fresh worker takes the dead one's place: one crash never fails the
cases around it (``concurrent.futures`` marks the whole pool broken instead). Workers
die with the driver: ``PR_SET_PDEATHSIG`` (Linux) plus a parent check between cases.

Dask: chunks are submitted to the scheduler at ``--scheduler``; a chunk whose worker
died (``KilledWorker``) is split into single cases, and a single case that kills its
worker again is ``crashed``. Dask itself reschedules a task whose worker disappeared.
"""
from __future__ import annotations

import collections
import ctypes
import os
import signal
import time
from typing import Any, Callable, Deque, Dict, List, Optional

from .spec import Case
from .worker import Plan, crashed_row, failed_row, one_blas_thread, run_case, warm

RETRIES = 2
_PR_SET_PDEATHSIG = 1


def chunk_size(remaining: int, workers: int, cap: int = 8) -> int:
    """Cases per chunk: small enough to balance the load, large enough to amortise."""
    return max(1, min(cap, remaining // max(4 * workers, 1)))


def _die_with_parent(parent: int) -> None:
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):      # not Linux: the parent check below remains
        pass
    if os.getppid() != parent:              # the parent died before prctl
        os._exit(0)


def _worker_main(conn, plan: Plan, parent: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)    # a terminal's ^C is the driver's
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _die_with_parent(parent)
    one_blas_thread()
    try:
        while True:
            chunk = conn.recv()
            if chunk is None:
                return
            for case in chunk:
                if os.getppid() != parent:
                    os._exit(0)
                conn.send(('start', case.case_id))
                conn.send(('row', run_case(plan, case)))
    except (EOFError, BrokenPipeError, KeyboardInterrupt):
        return


class LocalPool:
    """``n`` worker processes (fork), fed chunks; crash-tolerant (see module text)."""

    def __init__(self, plan: Plan, n: int, on_row: Callable[[Dict[str, Any]], None],
                 on_crash: Optional[Callable[[Case, int], None]] = None, chunk_cap: int = 8):
        import multiprocessing as mp
        self.ctx = mp.get_context('fork')
        self.plan = plan
        self.n = max(1, int(n))
        self.on_row = on_row
        self.on_crash = on_crash
        self.chunk_cap = chunk_cap
        self.workers: List[Dict[str, Any]] = []
        self.attempts: Dict[str, int] = collections.Counter()
        self.restarts = 0

    def _spawn(self) -> Dict[str, Any]:
        parent_end, child_end = self.ctx.Pipe()
        p = self.ctx.Process(target=_worker_main, args=(child_end, self.plan, os.getpid()),
                             daemon=True, name='ftc-campaign-worker')
        p.start()
        child_end.close()
        return {'proc': p, 'conn': parent_end, 'chunk': [], 'running': None}

    def run(self, cases: List[Case]) -> None:
        """Run ``cases``; returns when every one has a row (or raises KeyboardInterrupt)."""
        from multiprocessing.connection import wait
        queue: Deque[Case] = collections.deque(cases)
        if not queue:
            return
        one_blas_thread()
        warm(self.plan, queue[0])            # forked workers inherit the loaded kernels
        self.workers = [self._spawn() for _ in range(min(self.n, len(queue)))]
        try:
            for w in self.workers:
                self._feed(w, queue)
            while queue or any(w['chunk'] for w in self.workers):
                ready = wait([w['conn'] for w in self.workers if w['chunk']]
                             + [w['proc'].sentinel for w in self.workers if w['chunk']])
                for w in list(self.workers):
                    if w['conn'] in ready or w['proc'].sentinel in ready:
                        self._service(w, queue)
        except BaseException:
            self.close(wait=False)          # interrupted: the cases in flight are lost
            raise
        self.close()

    def _feed(self, w: Dict[str, Any], queue: Deque[Case]) -> None:
        if not queue:
            return
        k = chunk_size(len(queue), self.n, self.chunk_cap)
        chunk = [queue.popleft() for _ in range(min(k, len(queue)))]
        w['chunk'] = chunk
        w['conn'].send(chunk)

    def _service(self, w: Dict[str, Any], queue: Deque[Case]) -> None:
        try:
            while w['conn'].poll():
                kind, data = w['conn'].recv()
                if kind == 'start':
                    w['running'] = data
                elif kind == 'row':
                    w['chunk'] = [c for c in w['chunk'] if c.case_id != data['case_id']]
                    w['running'] = None
                    data['attempts'] = self.attempts.get(data['case_id'], 0) + 1
                    self.on_row(data)
                    if not w['chunk']:       # the worker reads its next chunk when done
                        self._feed(w, queue)
            if w['chunk'] and not w['proc'].is_alive():
                raise EOFError
        except (EOFError, ConnectionResetError, BrokenPipeError):
            self._died(w, queue)

    def _died(self, w: Dict[str, Any], queue: Deque[Case]) -> None:
        w['proc'].join(timeout=5)
        code = w['proc'].exitcode
        running = w['running']
        rest = []
        for case in w['chunk']:
            if case.case_id == running:
                self.attempts[case.case_id] += 1
                tries = self.attempts[case.case_id]
                if tries > RETRIES:
                    how = (f'signal {-code}' if code is not None and code < 0 else
                           f'exit code {code}')
                    self.on_row(crashed_row(case, tries, f'the worker process died ({how}) '
                                            f'on each of {tries} attempts'))
                else:
                    rest.append(case)
                    if self.on_crash is not None:
                        self.on_crash(case, tries)
            else:
                rest.append(case)
        queue.extendleft(reversed(rest))
        w['conn'].close()
        self.workers.remove(w)
        self.restarts += 1
        if queue:
            nw = self._spawn()
            self.workers.append(nw)
            self._feed(nw, queue)

    def close(self, wait: bool = True) -> None:
        """Stop the workers: a clean stop (SIGKILL after 5 s), or ``wait=False`` at once."""
        for w in self.workers:
            try:
                if wait:
                    w['conn'].send(None)
                else:
                    w['proc'].kill()
            except (OSError, BrokenPipeError):
                pass
        deadline = time.monotonic() + 5
        for w in self.workers:
            w['proc'].join(timeout=max(0.0, deadline - time.monotonic()))
            if w['proc'].is_alive():
                w['proc'].kill()
                w['proc'].join(timeout=5)
            w['conn'].close()
        self.workers = []


def run_dask(plan: Plan, cases: List[Case], on_row: Callable[[Dict[str, Any]], None],
             address: str, chunk_cap: int = 8, timeout: float = 60.0) -> int:
    """Run ``cases`` on the Dask scheduler at ``address``; returns the worker count seen."""
    try:
        from distributed import Client, as_completed
        from distributed.scheduler import KilledWorker
    except ImportError as exc:  # pragma: no cover - distributed is in requirements.lock
        raise RuntimeError('--scheduler needs dask.distributed (pip install distributed)') \
            from exc
    from .worker import run_chunk
    client = Client(address, timeout=timeout, set_as_default=False)
    try:
        n = max(1, len(client.scheduler_info().get('workers', {})))
        k = chunk_size(len(cases), n, chunk_cap)
        chunks = [cases[i:i + k] for i in range(0, len(cases), k)]
        chunk_of = {}
        submitted = []
        for chunk in chunks:
            f = client.submit(run_chunk, plan, chunk, pure=False)
            chunk_of[f.key] = chunk
            submitted.append(f)
        ac = as_completed(submitted, loop=client.loop)
        for fut in ac:
            chunk = chunk_of.pop(fut.key)
            try:
                rows = fut.result()
            except KilledWorker as exc:
                if len(chunk) > 1:          # which case killed it: run them one by one
                    for case in chunk:
                        f = client.submit(run_chunk, plan, [case], pure=False)
                        chunk_of[f.key] = [case]
                        ac.add(f)
                else:
                    on_row(crashed_row(chunk[0], RETRIES + 1, f'the Dask worker died '
                                       f'running it (KilledWorker: {exc})'))
                continue
            except Exception as exc:  # noqa: BLE001 - the task, not a case, failed
                for case in chunk:
                    on_row(failed_row(case, f'the Dask task failed: {type(exc).__name__}: '
                                      f'{exc}'))
                continue
            for row in rows:
                on_row(row)
        return n
    finally:
        client.close()


__all__ = ['LocalPool', 'RETRIES', 'chunk_size', 'run_dask']
