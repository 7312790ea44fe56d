"""Builds drwkv's C++ WKV kernels against torch.

``pip install -e .`` (after ``pip install -r requirements.txt``) builds in an isolated environment that
holds the build requirements of pyproject.toml: the same pinned torch as requirements.txt, cmeel-eigen,
ninja and setuptools. ``pip install --no-build-isolation -e .`` builds against the torch already
installed instead: faster, and what to use with any other torch (the extension must be compiled against
the torch that loads it).
"""
import glob
import os
import sys
import sysconfig

from setuptools import find_packages, setup
from torch.utils.cpp_extension import BuildExtension, CppExtension


def eigen_include_dir() -> str:
    """Eigen's headers come from the cmeel-eigen wheel (<site-packages>/cmeel.prefix/include/eigen3), which
    is in the isolated build environment's site-packages (on sys.path) or in the user's environment."""
    candidates = [os.environ.get("EIGEN_INCLUDE_DIR", "")]
    candidates += [os.path.join(p, "cmeel.prefix", "include", "eigen3") for p in sys.path if p]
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


def kernel_sources() -> list[str]:
    """Every op's C++ files (csrc/<op>/*.cpp) and the registration (csrc/ops.cpp); csrc/tests/ is ctest's."""
    sources = glob.glob("csrc/*.cpp") + glob.glob("csrc/*/*.cpp")
    return sorted(p for p in sources if not p.startswith(os.path.join("csrc", "tests", "")))


def requirements() -> list[str]:
    """The runtime requirements: requirements.txt's lines, one list for `pip install -r` and the package."""
    with open(os.path.join(os.path.dirname(os.path.abspath(__file__)), "requirements.txt")) as f:
        return [line for line in (raw.split("#")[0].strip() for raw in f) if line]


# -march=native: the kernels are built on the machine that runs them (pip install -e .).
# DRWKV_PORTABLE=1 builds for a generic x86-64-v3 target instead (e.g. for a wheel).
arch = ["-march=x86-64-v3"] if os.environ.get("DRWKV_PORTABLE") else ["-march=native"]
# -g0: no debug info (Python's default flags add -g); it was half the extension's size and pushed the wheel
# towards its 25 MB budget. Build with DRWKV_DEBUG=1 to keep it.
debug = [] if os.environ.get("DRWKV_DEBUG") else ["-g0"]
cxx_flags = ["-O3", "-fopenmp", "-std=c++17", "-DEIGEN_NO_DEBUG", *arch, *debug]

setup(
    name="drwkv",
    version="0.1.0",
    description="Decision-RWKV on CPUs: C++ WKV kernels, decision models, D'Claw environments",
    # envs/ installs as `drwkv_envs`, a name that cannot clash with other projects' `envs`.
    packages=find_packages(include=["drwkv", "drwkv.*"])
    + ["drwkv_envs." + p if p else "drwkv_envs" for p in [""] + find_packages("envs")],
    package_dir={"drwkv": "drwkv", "drwkv_envs": "envs"},
    # The committed policies: their reports and their actors' packs (no training checkpoint: those of
    # unfinished runs are committed in expert_runs/, outside the package).
    package_data={"drwkv": ["expert_policies/*.json", "expert_policies/actors/*.npz", "configs/*.json"]},
    ext_modules=[
        CppExtension(
            name="drwkv._C",
            sources=kernel_sources(),
            include_dirs=[os.path.abspath("csrc"), eigen_include_dir()],
            extra_compile_args={"cxx": cxx_flags},
            extra_link_args=["-fopenmp"],
        )
    ],
    cmdclass={"build_ext": BuildExtension},
    # The D'Claw ids in gymnasium's plugin group. gymnasium 1.x no longer loads this group by itself, so
    # `import drwkv` registers the same ids (without importing mujoco); register_envs is idempotent.
    entry_points={"gymnasium.envs": ["drwkv = drwkv_envs.registration:register_envs"]},
    install_requires=requirements(),
    python_requires=">=3.10",
)
