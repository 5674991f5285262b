"""The compiled engine (cellsim/sim/_core.pyx) is the one C extension; everything else is in pyproject.toml."""
from Cython.Build import cythonize
from setuptools import Extension, setup

setup(ext_modules=cythonize([Extension("cellsim.sim._core", ["cellsim/sim/_core.pyx"], language="c++",
                                       extra_compile_args=["-O3", "-ffp-contract=off"])],
                            compiler_directives={"language_level": 3}))
