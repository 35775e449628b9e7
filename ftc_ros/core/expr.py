"""Signals of time given as strings, parsed without ``eval``.

Scenario files give delays, disturbances and references as expressions in
``t`` built from the standard forms control engineers use::

    4 + 0.5*sin(t)            constant + sinusoid
    0.4*sin(0.1*t) + 0.3      a slowly varying disturbance
    2*step(t - 5)             a step of height 2 at t = 5 s (step(x) = 1 for x >= 0)
    1 - exp(-t/2)             first-order rise
    cos(2*pi*0.5*t + 0.3)     sinusoid with phase

Grammar (recursive descent, no other names are accepted)::

    expr   := term (('+' | '-') term)*
    term   := unary (('*' | '/') unary)*
    unary  := ('-' | '+') unary | power
    power  := atom ('^' unary)?          (also '**')
    atom   := NUMBER | 't' | 'pi' | FUNC '(' expr ')' | '(' expr ')'
    FUNC   := sin | cos | exp | step | abs | sqrt | tanh | sat (clip to [-1, 1])

A parsed :class:`Signal` evaluates on numpy arrays of times (vectorised), so
the engine evaluates whole blocks of steps at once; evaluation of the same
block always gives the same bits, whichever process does it.
"""
from __future__ import annotations

import re
from typing import Callable, List, Sequence, Tuple

import numpy as np

_TOKEN = re.compile(
    r'\s*(?:(?P<num>(?:\d+\.\d*|\.\d+|\d+)(?:[eE][+-]?\d+)?)|(?P<name>[A-Za-z_]\w*)'
    r'|(?P<op>\*\*|[-+*/^()]))')

_FUNCS = {
    'sin': np.sin,
    'cos': np.cos,
    'exp': np.exp,
    'abs': np.abs,
    'sqrt': np.sqrt,
    'tanh': np.tanh,
    'step': lambda x: (x >= 0.0).astype(float),
    'sat': lambda x: np.clip(x, -1.0, 1.0),
}


class ExprError(ValueError):
    """An expression string that is not one of the accepted forms."""


#: the deepest nesting (parentheses, function calls, signs, powers) the parser takes: it
#: recurses, so deeper text would end in a RecursionError
MAX_DEPTH = 64


Fn = Callable[[np.ndarray], np.ndarray]


class _Parser:
    def __init__(self, text: str):
        self.text = text
        self.tokens: List[Tuple[str, str, int]] = []
        pos = 0
        while pos < len(text):
            if text[pos:].strip() == '':
                break
            m = _TOKEN.match(text, pos)
            if not m or m.end() == pos:
                raise ExprError(f'unexpected character {text[pos:].strip()[0]!r} at position '
                                f'{pos} in {text!r}')
            kind = m.lastgroup
            self.tokens.append((kind, m.group(kind), m.start(kind)))
            pos = m.end()
        self.i = 0
        self.depth = 0

    def peek(self) -> Tuple[str, str, int]:
        return self.tokens[self.i] if self.i < len(self.tokens) else ('end', '', len(self.text))

    def take(self) -> Tuple[str, str, int]:
        tok = self.peek()
        self.i += 1
        return tok

    def expect(self, op: str) -> None:
        kind, val, pos = self.take()
        if val != op:
            raise ExprError(f'expected {op!r} at position {pos} in {self.text!r}, found '
                            f'{val or "end of text"!r}')

    def parse(self) -> Tuple[Fn, bool]:
        fn, const = self.expr()
        kind, val, pos = self.peek()
        if kind != 'end':
            raise ExprError(f'unexpected {val!r} at position {pos} in {self.text!r}')
        return fn, const

    def expr(self):
        fn, const = self.term()
        while self.peek()[1] in ('+', '-'):
            op = self.take()[1]
            rhs, c2 = self.term()
            fn = _bin(op, fn, rhs)
            const = const and c2
        return fn, const

    def term(self):
        fn, const = self.unary()
        while self.peek()[1] in ('*', '/'):
            op = self.take()[1]
            rhs, c2 = self.unary()
            fn = _bin(op, fn, rhs)
            const = const and c2
        return fn, const

    def unary(self):
        if self.depth >= MAX_DEPTH:
            raise ExprError(f'nested more than {MAX_DEPTH} levels deep at position '
                            f'{self.peek()[2]} in {self.text!r}')
        self.depth += 1
        try:
            if self.peek()[1] in ('-', '+'):
                op = self.take()[1]
                fn, const = self.unary()
                return ((lambda t, f=fn: -f(t)) if op == '-' else fn), const
            return self.power()
        finally:
            self.depth -= 1

    def power(self):
        fn, const = self.atom()
        if self.peek()[1] in ('^', '**'):
            self.take()
            rhs, c2 = self.unary()
            return _bin('^', fn, rhs), const and c2
        return fn, const

    def atom(self):
        kind, val, pos = self.take()
        if kind == 'num':
            c = float(val)
            return (lambda t, c=c: np.full(np.shape(t), c)), True
        if kind == 'name':
            if val == 't':
                return (lambda t: np.asarray(t, dtype=float) + 0.0), False
            if val == 'pi':
                return (lambda t: np.full(np.shape(t), np.pi)), True
            if val in _FUNCS:
                self.expect('(')
                arg, const = self.expr()
                self.expect(')')
                f = _FUNCS[val]
                return (lambda t, f=f, a=arg: f(a(t))), const
            raise ExprError(f'unknown name {val!r} at position {pos} in {self.text!r} '
                            f'(allowed: t, pi, {", ".join(sorted(_FUNCS))})')
        if val == '(':
            fn = self.expr()
            self.expect(')')
            return fn
        raise ExprError(f'unexpected {val or "end of text"!r} at position {pos} in '
                        f'{self.text!r}')


def _bin(op: str, a: Fn, b: Fn) -> Fn:
    if op == '+':
        return lambda t: a(t) + b(t)
    if op == '-':
        return lambda t: a(t) - b(t)
    if op == '*':
        return lambda t: a(t) * b(t)
    if op == '/':
        return lambda t: a(t) / b(t)
    return lambda t: a(t) ** b(t)


class Signal:
    """A scalar signal s(t) parsed from an expression string."""

    def __init__(self, text: str):
        if not isinstance(text, str) or not text.strip():
            raise ExprError(f'expected a non-empty expression string, found {text!r}')
        self.text = text
        self._fn, self.constant = _Parser(text).parse()

    def __call__(self, t) -> np.ndarray:
        """Evaluate at a scalar or an array of times (returns an array)."""
        with np.errstate(all='ignore'):
            return np.asarray(self._fn(np.asarray(t, dtype=float)), dtype=float)

    def __repr__(self) -> str:
        return f'Signal({self.text!r})'


class VectorSignal:
    """A vector signal: one :class:`Signal` per component."""

    def __init__(self, texts: Sequence[str]):
        self.texts = list(texts)
        self.components = [Signal(s) for s in self.texts]

    @property
    def size(self) -> int:
        """Number of components."""
        return len(self.components)

    def __call__(self, t) -> np.ndarray:
        """Evaluate at an array of times: shape (len(t), size)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.empty((t.shape[0], self.size))
        for j, c in enumerate(self.components):
            out[:, j] = c(t)
        return out


def parse(text: str) -> Signal:
    """Parse one expression; raises :class:`ExprError` naming the offending token."""
    return Signal(text)
