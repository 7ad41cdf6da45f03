"""
Arithmetic kernels: the functions of plain floats that the classes call and a batch compiles.

A kernel takes and returns floats (and tuples of floats), calls only :mod:`math` and other
kernels, and holds no state: the classes around it keep the state, the checks and the
exceptions. The nodes and the pure simulator run the kernels as Python;
:mod:`wmr_backstepping.runtime.batch` compiles the same functions with numba to step many
draws at once. Both give the same bits: IEEE arithmetic in the order written (numba neither
reorders nor contracts to fused multiply-adds without ``fastmath``) and the same libm for
``math.cos`` and the rest. This module imports nothing: the core needs no compiler.
"""

from typing import Callable, List, TypeVar

Function = TypeVar('Function', bound=Callable)

#: Every kernel, in the order defined (the batch registers each with numba).
KERNELS: List[Callable] = []


def kernel(function: Function) -> Function:
    """
    Mark a function of plain floats as a kernel, unchanged.

    :param function: the kernel
    :returns: the same function
    """
    KERNELS.append(function)
    return function
