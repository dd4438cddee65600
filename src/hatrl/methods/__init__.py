"""Methods: a policy + which parameter groups train when (pretraining and transfer) + how a transfer initializes
its policy from a source run. One module per method family; importing this package registers them all:

* :mod:`~hatrl.methods.flat`: ``gaussian`` (the Scratch baseline) and ``finetune`` (its transfer);
* :mod:`~hatrl.methods.hat`: ``hat`` and ``mcp`` (the composite policy with and without HAT's regularizers);
* :mod:`~hatrl.methods.mlsh`: ``mlsh``;
* :mod:`~hatrl.methods.option_critic`: ``option-critic``.

The engine (:mod:`hatrl.algos.ppo`) is the same for every method. :data:`METHODS` is this registry of hatrl
methods (what ``--method`` takes); the paper's methods, each a pretraining and a transfer method of this registry,
are :data:`hatrl.paper.PAPER_METHODS`.
"""

from hatrl.methods import flat, hat, mlsh, option_critic  # noqa: F401  (importing registers them)
from hatrl.methods.registry import METHODS, Method, get_method, register_method

__all__ = ["METHODS", "Method", "get_method", "register_method"]
