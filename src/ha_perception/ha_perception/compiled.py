"""A function through ``torch.compile``, eager after the compiler's first failure.

``torch.compile`` (Inductor) fuses the small kernels of a forward into a few generated ones,
which on a CPU is what an encode or a CEM population pays for; it compiles once per input shape
(``dynamic=False``: seconds to tens of seconds each) and needs a C++ compiler. If the first
compiled call fails, it warns once and runs the same function eagerly from then on. A caller that
must not wait for a compile calls the eager function itself (:attr:`Compiled.eager`).
"""
from __future__ import annotations

import warnings
from typing import Callable

import torch

__all__ = ["Compiled", "RECOMPILE_LIMIT"]

#: compiled graphs kept per function (models x batch sizes x K) before torch runs it eagerly
RECOMPILE_LIMIT = 64


class Compiled:
    """``fn`` compiled, falling back to ``fn`` itself (module doc); ``what`` names it in the
    warning."""

    def __init__(self, fn: Callable, what: str) -> None:
        self.eager, self.what = fn, what
        # every model compiled in this process shares one cache entry list per function: a
        # node that reloads models and meets new batch sizes or K would pass torch's default
        # of 8 and run the rest eagerly without a word
        torch._dynamo.config.cache_size_limit = max(torch._dynamo.config.cache_size_limit,
                                                    RECOMPILE_LIMIT)
        self.compiled: Callable | None = torch.compile(fn, dynamic=False)
        self.failure: str | None = None  #: why compiling failed ("TypeError: ..."), if it did

    def __call__(self, *args, **kwargs):
        if self.compiled is not None:
            try:
                return self.compiled(*args, **kwargs)
            except Exception as exc:
                # the compiler's own failure: the eager function is the same arithmetic
                self.compiled, self.failure = None, (f"{type(exc).__name__}: "
                                                     f"{str(exc).splitlines()[0][:200]}")
                warnings.warn(f"torch.compile of {self.what} failed ({self.failure}); running "
                              f"it eagerly", RuntimeWarning, stacklevel=2)
        return self.eager(*args, **kwargs)
