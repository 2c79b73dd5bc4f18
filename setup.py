"""Builds the optional C extension of the GED kernel (subta/scene/_gedfast.c); the rest of the
package is configured in pyproject.toml. Where no C compiler is found the build goes on without
it and the kernel runs its pure-Python path (the same results)."""

from setuptools import Extension, setup

setup(ext_modules=[Extension("subta.scene._gedfast", ["subta/scene/_gedfast.c"], optional=True,
                             extra_compile_args=["-O2"])])
