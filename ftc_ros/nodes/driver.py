"""The step protocol every reactive node follows, in lockstep and in realtime (one place).

A reactive node (the controller, the actuator layer, the plant's input side)
computes its output for step k from inputs that carry step k. What it does
with an arriving message is decided here, by :meth:`StepSync.offer`:

lockstep (reliable, KEEP_ALL; the run is bit-identical to the offline one)
    * the *trigger* input of step k < next: a resend (the plant resent state k
      because our answer was lost or late): answer again with the cached output
      (:data:`RESEND`, :meth:`StepSync.cached`), compute nothing;
    * trigger of step k > next: a step was skipped: :data:`JUMP` (an error: the
      run cannot stay bit-identical);
    * every input of step ``next`` held: :data:`READY` with them; else :data:`WAIT`.
    Other inputs of a step >= next are held until their step comes.

realtime (best effort, depth 1; zero-order hold)
    * trigger of step k < next: out of date, dropped (:data:`STALE`), or, with
      ``late='take'`` (the plant: a late input is still the newest it has),
      taken;
    * else :data:`READY` at once, each other input of step k if it came, else the
      newest one of a step before k (inputs may come ahead: the reference; none
      yet: :data:`WAIT`). A step may be skipped.

The node then runs its role for step k and hands its output message to
:meth:`StepSync.sent`, so a resend gets the very same answer.
"""
from __future__ import annotations

from typing import Any, Callable, Dict, Optional, Sequence, Tuple

READY = 'ready'
WAIT = 'wait'
RESEND = 'resend'
JUMP = 'jump'
STALE = 'stale'


class StepSync:
    """Inputs by step, the output cache, and the verdict for each arriving message."""

    #: realtime: the most messages of one non-trigger input held (when no trigger comes)
    HELD_MAX = 10_000

    def __init__(self, mode: str, inputs: Sequence[str], trigger: str, keep: int = 20,
                 late: str = 'drop'):
        if late not in ('drop', 'take'):
            raise ValueError(f"late: expected 'drop' or 'take', found {late!r}")
        if mode not in ('lockstep', 'realtime'):
            raise ValueError(f'graph.mode: expected lockstep or realtime, found {mode!r}')
        if trigger not in inputs:
            raise ValueError(f'trigger {trigger!r} is not one of the inputs {list(inputs)}')
        self.mode = mode
        self.inputs = tuple(inputs)
        self.trigger = trigger
        self.keep = int(keep)
        self.late = late
        self.held: Dict[str, Dict[int, Any]] = {name: {} for name in self.inputs}
        self._sent: Dict[int, Any] = {}

    def offer(self, name: str, step: int, value: Any, next_step: int
              ) -> Tuple[str, Optional[Dict[str, Any]]]:
        """A message of input ``name`` for ``step`` arrived; the role is at ``next_step``.

        Returns (verdict, inputs): inputs (name -> value of the step to compute, under
        key ``'step'`` its number) only with READY.
        """
        step = int(step)
        if self.mode == 'lockstep':
            return self._lockstep(name, step, value, int(next_step))
        return self._realtime(name, step, value, int(next_step))

    def _lockstep(self, name, step, value, nxt):
        if name == self.trigger:
            if step < nxt:
                return RESEND, None
            if step > nxt:
                return JUMP, None
        elif step < nxt:
            return WAIT, None           # an input of a step already done (resent): nothing new
        self.held[name][step] = value
        return self._complete(nxt)

    def _complete(self, k):
        if all(k in self.held[n] for n in self.inputs):
            got = {n: self.held[n].pop(k) for n in self.inputs}
            if not k & 63:              # nothing older than k is needed any more (a resend's
                for n in self.inputs:   # left-overs: looked for every 64 steps, not each)
                    for old in [j for j in self.held[n] if j < k]:
                        del self.held[n][old]
            got['step'] = k
            return READY, got
        return WAIT, None

    def _realtime(self, name, step, value, nxt):
        if name != self.trigger:
            held = self.held[name]
            held[step] = value
            if len(held) > self.HELD_MAX:     # no trigger for long: keep the newest ones
                for old in sorted(held)[:len(held) - self.HELD_MAX]:
                    del held[old]
            return WAIT, None
        if step < nxt and self.late == 'drop':
            return STALE, None
        got = {'step': step, self.trigger: value}
        for n in self.inputs:
            if n == self.trigger:
                continue
            held = self.held[n]
            v = held.get(step)
            if v is None:           # the newest one not ahead of step k (inputs may come ahead)
                older = [j for j in held if j < step]
                v = held[max(older)] if older else None
            if v is None:
                return WAIT, None
            got[n] = v
            # inputs of steps before k are not needed any more (the one used is kept: the
            # fallback of a later step whose own input is lost); those ahead of k stay
            if len(held) > self.keep:
                for old in [j for j in held if j < step]:
                    del held[old]
                held.setdefault(step, v)
        return READY, got

    def retry(self, next_step: int) -> Tuple[str, Optional[Dict[str, Any]]]:
        """Lockstep: the inputs of ``next_step`` again (after an input was held)."""
        return self._complete(int(next_step))

    def sent(self, step: int, message: Any) -> None:
        """Keep the output of ``step`` for resends (the last ``keep`` steps)."""
        self._sent[int(step)] = message
        self._sent.pop(int(step) - self.keep, None)

    def cached(self, step: int) -> Optional[Any]:
        """The output sent for ``step`` (None when it is older than the cache)."""
        return self._sent.get(int(step))

    def answer_resend(self, step: int, publish: Callable[[Any], None]) -> bool:
        """Publish the cached output of ``step`` again; False when there is none."""
        msg = self.cached(step)
        if msg is not None:
            publish(msg)
        return msg is not None
