"""Builds drwkv's C++ WKV kernels against the installed torch.

Install with ``pip install --no-build-isolation -e .`` after ``pip install -r requirements.txt``:
the extension must be compiled against the very torch that will load it, so we build in the user's
environment rather than in an isolated one (which would fetch a different torch).
"""
import glob
import os
import sysconfig

from setuptools import find_packages, setup
from torch.utils.cpp_extension import BuildExtension, CppExtension


def eigen_include_dir() -> str:
    """Eigen's headers come from the cmeel-eigen wheel (site-packages/cmeel.prefix/include/eigen3)."""
    candidates = [os.environ.get("EIGEN_INCLUDE_DIR", "")]
    for key in ("purelib", "platlib"):
        candidates.append(os.path.join(sysconfig.get_paths()[key], "cmeel.prefix", "include", "eigen3"))
    candidates.append("/usr/include/eigen3")
    for path in candidates:
        if path and os.path.isfile(os.path.join(path, "Eigen", "Core")):
            return path
    raise RuntimeError(
        "Eigen headers not found: `pip install cmeel-eigen` (it is in requirements.txt) "
        "or set EIGEN_INCLUDE_DIR to a folder containing Eigen/Core."
    )


# -march=native: the kernels are built on the machine that runs them (pip install -e .).
# DRWKV_PORTABLE=1 builds for a generic x86-64-v3 target instead (e.g. for a wheel).
arch = ["-march=x86-64-v3"] if os.environ.get("DRWKV_PORTABLE") else ["-march=native"]
cxx_flags = ["-O3", "-fopenmp", "-std=c++17", "-DEIGEN_NO_DEBUG", *arch]

setup(
    name="drwkv",
    version="0.1.0",
    description="Decision-RWKV on CPUs: C++ WKV kernels, decision models, D'Claw environments",
    # envs/ installs as `drwkv_envs`, a name that cannot clash with other projects' `envs`.
    packages=find_packages(include=["drwkv", "drwkv.*"])
    + ["drwkv_envs." + p if p else "drwkv_envs" for p in [""] + find_packages("envs")],
    package_dir={"drwkv": "drwkv", "drwkv_envs": "envs"},
    package_data={"drwkv": ["expert_policies/*.npz", "expert_policies/*.json", "configs/*.json"]},
    ext_modules=[
        CppExtension(
            name="drwkv._C",
            sources=sorted(glob.glob("csrc/*.cpp")),
            include_dirs=[os.path.abspath("csrc"), eigen_include_dir()],
            extra_compile_args={"cxx": cxx_flags},
            extra_link_args=["-fopenmp"],
        )
    ],
    cmdclass={"build_ext": BuildExtension},
    python_requires=">=3.10",
)
