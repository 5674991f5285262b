"""cellsim: a Cell Broadband Engine-style multi-core simulator and dataflow runtime.

Descriptions (``machine``, ``graph``, ``plan``) are apart from execution (``runtime``, on PoCL) and from
timing (``sim``); ``report`` and ``trace`` are the outputs every command shares.
"""
__version__ = "0.1.0"
