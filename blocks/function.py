"""A memoryless block given by an expression of its inputs and time."""

from __future__ import annotations

import keyword

import numpy as np

from blocks.base import REQUIRED, BlockError, FunctionBlock, NotCompiled, Param, StepError, component
from blocks.expression import MATH_NAMESPACE, ExpressionError, compile_expression, evaluate
from blocks.float_code import float_code

__all__ = ["Function"]


class Function(FunctionBlock):
    """``y = f(u1, ..., un, t)`` written as an expression.

    The expression (syntax of :mod:`blocks.expression`) is validated and compiled
    once, when the block is built, and evaluated once per sample hit on whole
    batches: every input is an array of shape ``(batch, width)``, so numpy
    operations and the elementwise math functions act on all runs at once.

    Names available: ``u1`` ... ``un`` (the inputs; with one input also ``u``),
    ``t`` (time, s), the math namespace (``sin``, ``sqrt``, ``clip``, ``where``,
    ``pi``, ...) and the entries of ``params``. With array operands
    ``a if c else b`` and ``and``/``or``/``not`` act elementwise.

    Element ``i`` of an input across the batch is ``u[:, i]`` (shape ``(batch,)``);
    a vector output is built with ``column_stack([u[:, 1], -u[:, 0]])``; a matrix
    gain is ``u @ transpose(K)``; a reduction per run needs ``axis=1``
    (``sum(u, axis=1)``), since reductions act on the whole array as in numpy.

    The result must broadcast to ``(batch, width)``. With ``width`` 1 a result of
    shape ``(batch,)`` is one value per run.

    In the compiled step an elementwise expression (numbers, ``t``, inputs of
    width 1 or the output width, arithmetic, comparisons, conditionals and the
    elementwise math functions; see :func:`blocks.float_code.float_code`)
    becomes float code per output element; anything else (indexing, matrix
    products, reductions, ``%``, ``//``) runs this numpy evaluation instead.

    Ports
    -----
    in : width any, unit any
        The input when ``n_inputs`` is 1 (names ``u`` and ``u1``).
    in1 ... inN : width any, unit any
        The inputs when ``n_inputs`` is not 1 (names ``u1`` ... ``uN``).
    out : width ``width`` (default: the inputs' width), unit any
        ``f(u1, ..., un, t)``.

    Parameters
    ----------
    expr : str
        The expression for the output.
    n_inputs : int
        Number of inputs (0 for a function of ``t`` only, which needs ``width``).
    width : int or None
        Output width; by default the common width of the inputs (elementwise
        expressions). Give it when the expression changes the width.
    params : dict
        Named constants used by ``expr``: numbers, numeric lists, or
        expression strings; in a diagram the loader evaluates the strings over
        the diagram's parameters, so ``{"m": "m", "g": "g"}`` makes them
        available to ``expr``.
    """

    parameters = {
        "expr": Param(REQUIRED, "", "expression for the output", kind="str"),
        "n_inputs": Param(1, "", "number of inputs", kind="int"),
        "width": Param(None, "", "output width (default: the inputs' width)", kind="int"),
        "params": Param({}, "", "named constants used by expr (strings: expressions over diagram parameters)",
                        kind="mapping"),
    }

    def setup(self) -> None:
        n = self.p["n_inputs"]
        if n < 0:
            raise BlockError(f"parameter 'n_inputs' must be 0 or more, got {n}", param="n_inputs")
        width = self.p["width"]
        if width is not None and width < 1:
            raise BlockError(f"parameter 'width' must be at least 1, got {width}", param="width")
        if n == 0 and width is None:
            raise BlockError("parameter 'width' is required when 'n_inputs' is 0", param="width")

        if n == 1:
            self.declare_input("in")
            self._input_names = (("u", "u1"),)
        else:
            for i in range(1, n + 1):
                self.declare_input(f"in{i}")
            self._input_names = tuple((f"u{i}",) for i in range(1, n + 1))
        self.declare_output("out", width)

        reserved = {"t"} | {name for names in self._input_names for name in names}
        constants = self._constants(self.p["params"], reserved)
        self._ns = {**MATH_NAMESPACE, **constants, "t": 0.0}
        for names in self._input_names:
            for name in names:
                self._ns[name] = None
        try:
            self._fn = compile_expression(self.p["expr"], self._ns.keys())
        except ExpressionError as exc:
            raise BlockError(str(exc), param="expr") from None

    @staticmethod
    def _constants(params: dict, reserved: set[str]) -> dict:
        out = {}
        for name, value in params.items():
            if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name) or name.startswith("__"):
                raise BlockError(f"params name {name!r} is not a valid identifier", param="params")
            if name in reserved:
                raise BlockError(f"params name '{name}' is reserved for an input or time", param="params")
            try:
                if isinstance(value, str):
                    value = evaluate(value, MATH_NAMESPACE)
                arr = np.asarray(value, dtype=float)
            except ExpressionError as exc:
                raise BlockError(f"params entry '{name}': {exc}", param="params") from None
            except (TypeError, ValueError):
                raise BlockError(f"params entry '{name}' must be numeric, got {value!r}", param="params") from None
            out[name] = float(arr) if arr.ndim == 0 else arr
        return out

    def infer_widths(self, in_widths: dict[str, int | None]) -> dict[str, int | None]:
        if self.p["width"] is not None:
            return {"out": self.p["width"]}
        return super().infer_widths(in_widths)

    def initialize(self, batch: int, rng: np.random.Generator) -> None:
        self._shape = (batch, self.out_width["out"])

    def output(self, t: float, u: list[np.ndarray]) -> tuple:
        ns = self._ns
        ns["t"] = t
        for names, value in zip(self._input_names, u):
            for name in names:
                ns[name] = value
        try:
            y = np.asarray(self._fn(ns), dtype=float)
        except ExpressionError as exc:
            raise StepError(f"expr: {exc}") from None
        except (TypeError, ValueError):
            raise StepError(f"expr: the result is not a numeric array: '{self.p['expr']}'") from None
        batch, width = self._shape
        if y.ndim == 1 and width == 1 and y.shape[0] == batch:
            y = y.reshape(batch, 1)
        try:
            fits = np.broadcast_shapes(y.shape, self._shape) == self._shape
        except ValueError:
            fits = False
        if not fits:
            raise StepError(
                f"expr: the result has shape {y.shape}, which does not fit the output "
                f"(batch {batch}, width {width})"
            )
        return (y,)

    def emit(self, g) -> None:
        width = len(g.y[0])
        if any(len(names) not in (1, width) for names in g.u):
            raise NotCompiled("Function with inputs of another width than the output")
        for j, yj in enumerate(g.y[0]):
            variables = {"t": (g.t, False)}
            for names, comps in zip(self._input_names, g.u):
                for name in names:
                    variables[name] = (component(comps, j), True)
            code = float_code(self.p["expr"], self._ns, variables, j, width, g.const, g.temp, g.output)
            g.output(f"{yj} = {code}")
