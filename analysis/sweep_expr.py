"""Safe expressions over a sweep's columns: constraints and objectives.

The language of ``--where``, ``--minimise``, ``--heatmap`` and
``--pareto``; parsed here, never handed to ``eval``::

    force_error_rms_N_post < 0.5 and max(chattering_index) < 500
    not (stc_beta >= 100 or flex_max_rad[2] > 1e-3)
    force_error_rms_N_post + 1e-3 * mean(chattering_index)

* numbers (``0.5``, ``1e-3``), column names (a parameter such as
  ``stc_beta`` or ``stc_alpha[1]``, a metric such as ``position_error_rms_m``
  or one joint of a per-joint metric, ``chattering_index[0]``);
* ``max(...)``, ``min(...)``, ``mean(...)`` over their arguments, where a
  per-joint metric named alone (``max(chattering_index)``) stands for its
  three joints; ``abs(x)``;
* ``+ - * /``, comparisons ``< <= > >= == !=`` (chained: ``0.1 < x <
  0.5``), ``and``, ``or``, ``not``, parentheses.

A metric that a point lacks (NULL) is NaN: a comparison with it is false,
arithmetic with it gives NaN.
"""

from __future__ import annotations

import difflib
import operator
import re

import numpy as np

from .errors import FlexforceError

__all__ = ["Expression", "parse_expression"]

_TOKEN = re.compile(r"""
    (?P<space>\s+)
  | (?P<number>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)
  | (?P<name>[A-Za-z_][A-Za-z0-9_]*(?:\[\d+\])?)
  | (?P<op><=|>=|==|!=|<|>|\(|\)|\+|-|\*|/|,)
""", re.VERBOSE)

_COMPARE = {"<": operator.lt, "<=": operator.le, ">": operator.gt,
            ">=": operator.ge, "==": operator.eq, "!=": operator.ne}
_ARITHMETIC = {"+": operator.add, "-": operator.sub, "*": operator.mul,
               "/": operator.truediv}
_REDUCE = {"max": np.max, "min": np.min, "mean": np.mean}
_KEYWORDS = {"and", "or", "not"}


def _tokens(text):
    position = 0
    out = []
    while position < len(text):
        match = _TOKEN.match(text, position)
        if not match:
            raise FlexforceError(f"{text!r}: unexpected {text[position]!r} at "
                                 f"position {position + 1}")
        if match.lastgroup != "space":
            out.append((match.lastgroup, match.group(), position))
        position = match.end()
    out.append(("end", "", len(text)))
    return out


class _Parser:
    """Recursive descent; each node is (kind, evaluate) with kind
    "bool" or "number" and evaluate(columns) -> array."""

    def __init__(self, text, columns):
        self.text = text
        self.columns = columns
        self.tokens = _tokens(text)
        self.at = 0
        self.names = []

    def fail(self, message, token=None):
        token = token or self.tokens[self.at]
        where = ("at the end" if token[0] == "end" else
                 f"at {token[1]!r}, position {token[2] + 1}")
        raise FlexforceError(f"{self.text!r}: {message} ({where})")

    def peek(self):
        return self.tokens[self.at]

    def take(self, value=None):
        token = self.tokens[self.at]
        if value is not None and token[1] != value:
            self.fail(f"expected {value!r}")
        self.at += 1
        return token

    def parse(self):
        node = self.disjunction()
        if self.peek()[0] != "end":
            self.fail("unexpected")
        return node

    def disjunction(self):
        node = self.conjunction()
        while self.peek()[1] == "or":
            token = self.take()
            node = self._logic(node, self.conjunction(), np.logical_or, token)
        return node

    def conjunction(self):
        node = self.negation()
        while self.peek()[1] == "and":
            token = self.take()
            node = self._logic(node, self.negation(), np.logical_and, token)
        return node

    def _logic(self, left, right, combine, token):
        if left[0] != "bool" or right[0] != "bool":
            self.fail(f"{token[1]!r} joins conditions (comparisons), not "
                      f"values", token)
        return "bool", lambda c: combine(left[1](c), right[1](c))

    def negation(self):
        if self.peek()[1] == "not":
            token = self.take()
            node = self.negation()
            if node[0] != "bool":
                self.fail("'not' takes a condition", token)
            return "bool", lambda c: np.logical_not(node[1](c))
        return self.comparison()

    def comparison(self):
        first = self.sum()
        links = []
        while self.peek()[1] in _COMPARE:
            token = self.take()
            links.append((token, self.sum()))
        if not links:
            return first
        operands = [first] + [node for _, node in links]
        for i, node in enumerate(operands):
            if node[0] != "number":
                self.fail("comparisons take values, not conditions",
                          links[max(i - 1, 0)][0])
        tests = [(_COMPARE[token[1]], operands[i], operands[i + 1])
                 for i, (token, _) in enumerate(links)]

        def evaluate(c):
            result = None
            for test, left, right in tests:
                with np.errstate(invalid="ignore"):
                    part = test(left[1](c), right[1](c))
                result = part if result is None else result & part
            return result
        return "bool", evaluate

    def sum(self):
        node = self.product()
        while self.peek()[1] in ("+", "-"):
            token = self.take()
            node = self._arithmetic(node, self.product(), token)
        return node

    def product(self):
        node = self.unary()
        while self.peek()[1] in ("*", "/"):
            token = self.take()
            node = self._arithmetic(node, self.unary(), token)
        return node

    def _arithmetic(self, left, right, token):
        if left[0] != "number" or right[0] != "number":
            self.fail(f"{token[1]!r} takes values", token)
        apply = _ARITHMETIC[token[1]]

        def evaluate(c):
            with np.errstate(divide="ignore", invalid="ignore"):
                return apply(left[1](c), right[1](c))
        return "number", evaluate

    def unary(self):
        if self.peek()[1] == "-":
            token = self.take()
            node = self.unary()
            if node[0] != "number":
                self.fail("'-' takes a value", token)
            return "number", lambda c: -node[1](c)
        return self.atom()

    def atom(self):
        kind, value, _ = token = self.take()
        if kind == "number":
            number = float(value)
            return "number", lambda c: number
        if value == "(":
            node = self.disjunction()
            self.take(")")
            return node
        if kind == "name" and value not in _KEYWORDS:
            if self.peek()[1] == "(":
                return self.call(token)
            return "number", self.column(token)
        self.fail("expected a number, a name or '('", token)

    def call(self, token):
        name = token[1]
        if name not in _REDUCE and name != "abs":
            self.fail(f"unknown function {name!r} (max, min, mean, abs)",
                      token)
        self.take("(")
        arguments = []
        while True:
            following = self.tokens[self.at + 1][1]
            if self.peek()[0] == "name" and following in (",", ")") and \
                    self.joint_names(self.peek()[1]):
                arguments += [self.column((None, n, None))
                              for n in self.joint_names(self.take()[1])]
            else:
                node = self.sum()
                if node[0] != "number":
                    self.fail(f"{name}() takes values", token)
                arguments.append(node[1])
            if self.peek()[1] == ",":
                self.take()
                continue
            self.take(")")
            break
        if name == "abs":
            if len(arguments) != 1:
                self.fail("abs() takes one value", token)
            only = arguments[0]
            return "number", lambda c: np.abs(only(c))
        reduce = _REDUCE[name]

        def evaluate(c):
            parts = np.broadcast_arrays(*(np.asarray(a(c), dtype=float)
                                          for a in arguments))
            return reduce(np.stack(parts), axis=0)
        return "number", evaluate

    def joint_names(self, name):
        if name in self.columns or "[" in name:
            return []
        names = [f"{name}[{j}]" for j in range(3)]
        return names if all(n in self.columns for n in names) else []

    def column(self, token):
        name = token[1]
        if name not in self.columns:
            if self.joint_names(name):
                self.fail(f"{name} has one value per joint: write "
                          f"max({name}), min({name}), mean({name}) or "
                          f"{name}[0]", token)
            close = difflib.get_close_matches(name, list(self.columns), 3)
            if close:
                hint = f"; did you mean {', '.join(close)}?"
            else:
                numeric = sorted({re.sub(r"\[\d+\]$", "", column)
                                  for column, kind in self.columns.items()
                                  if kind is not None})
                hint = f"; numeric columns: {', '.join(numeric)}"
            self.fail(f"unknown column {name!r}{hint}", token)
        if self.columns[name] is None:
            self.fail(f"{name} is not numeric", token)
        self.names.append(name)
        return lambda c: np.asarray(c[name], dtype=float)


class Expression:
    """A parsed expression.

    Attributes
    ----------
    text : str
    is_condition : bool
        True for a condition (comparisons, and/or/not), False for a value.
    names : list of str
        The columns it reads.
    """

    def __init__(self, text, kind, evaluate, names):
        self.text = text
        self.is_condition = kind == "bool"
        self._evaluate = evaluate
        self.names = names

    def __call__(self, columns):
        """Evaluate on ``{column: float array}``; one value per row."""
        rows = len(next(iter(columns.values()))) if columns else 0
        return np.broadcast_to(self._evaluate(columns), (rows,)).copy()

    def __str__(self):
        return self.text


def parse_expression(text, columns, want=None):
    """Parse `text` against the columns of a sweep.

    Parameters
    ----------
    text : str
    columns : dict or collection of str
        The numeric column names; a dict may map non-numeric ones to None,
        so that the error says so.
    want : {"condition", "value"}, optional
        Require a condition (``--where``) or a value (``--minimise``).

    Returns
    -------
    Expression

    Raises
    ------
    FlexforceError
        A syntax error, an unknown column or function, a per-joint metric
        outside a reduction, or the wrong kind of expression.
    """
    if not isinstance(columns, dict):
        columns = {name: True for name in columns}
    parser = _Parser(str(text), columns)
    kind, evaluate = parser.parse()
    if want == "condition" and kind != "bool":
        raise FlexforceError(f"{text!r}: a condition needs a comparison, "
                             f"e.g. {text} < 1")
    if want == "value" and kind != "number":
        raise FlexforceError(f"{text!r}: expected a value (a metric or an "
                             f"arithmetic expression), not a condition")
    return Expression(str(text), kind, evaluate, parser.names)
