"""Functional execution of task graphs on PoCL: the only package that touches OpenCL objects."""
from .executor import Arena, FunctionalResult, run_functional
from .ocl import OclDevice, get_device

__all__ = ["Arena", "FunctionalResult", "OclDevice", "get_device", "run_functional"]
